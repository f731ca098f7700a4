"""``phasecat doctor`` finds where the job tables, the store and the catalogue disagree, and repairs it.

Real processes, embedded (SQLite broker, local store) and distributed (redis-server, versitygw): a small
campaign goes through a worker; then each inconsistency is made as it happens in operation —

* **stuck**: the worker is ``SIGKILL``ed while it holds every set in ``extracting`` and no other worker
  comes (a short ``PHASECAT_DOCTOR_STALE_S`` stands for the visibility timeout);
* **orphan result**: the catalogue loses a version (rows deleted, as a restore from an older backup would)
  while its result stays in the store;
* **missing result**: a done set's result object is deleted from the store;
* **missing frames**: a catalogued set's frames are deleted from the store;

and ``doctor`` must name each (exit 3), ``doctor --repair`` must repair the first three (requeue, publish,
run again) and report the fourth, after which the pipeline agrees with itself again.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import text

from phasecat.services.jobs import JobStore, State
from phasecat.services.sql import get_engine
from phasecat.services.stores import open_store
from phasecat.testing.servers import Process, settings_for, wait_for, worker, worker_ready
from tests.support.campaign_data import write_campaign

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _cli(env: dict[str, str], *argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "phasecat.services.cli", *argv], env=env, capture_output=True,
                          text=True, timeout=300)


def _doctor(env: dict[str, str], *flags: str) -> tuple[int, dict[str, Any]]:
    r = _cli(env, "doctor", "--json", *flags)
    assert r.returncode in (0, 3), r.stderr[-3000:]
    return r.returncode, json.loads(r.stdout)


def _kinds(report: dict[str, Any]) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for p in report["problems"]:
        out.setdefault(p["kind"], set()).add(p["subject"])
    return out


def _kill(w: Process) -> None:
    os.killpg(w.pid, signal.SIGKILL)  # the main process and its pool: nothing acknowledges, nothing finishes
    w.stop()


@pytest.mark.parametrize("mode", ["embedded", pytest.param("distributed")])
def test_doctor_finds_and_repairs_each_inconsistency(tmp_path: Path, mode: str,
                                                     request: pytest.FixtureRequest) -> None:
    env = dict(request.getfixturevalue(f"{mode}_env"))
    hold = tmp_path / "hold"
    env.update(PHASECAT_PUBLISH="published", PHASECAT_RENDER_PREVIEWS="false", PHASECAT_DOCTOR_STALE_S="2",
               PHASECAT_TEST_HOLD_FILE=str(hold))
    settings = settings_for(env)
    jobs, store = JobStore(settings.database.url), open_store(settings)
    manifest = write_campaign(tmp_path / "campaign", campaign="doc")

    # stuck: every set held in extracting, then the worker killed
    hold.touch()
    w1 = worker(env, tmp_path / "w1.log", queues="extract,photon", concurrency=3)
    wait_for(lambda: worker_ready(w1), timeout=180, what="worker ready")
    run = _cli(env, "campaign", "run", str(manifest), "--no-worker", "--json")
    assert run.returncode == 0, run.stderr[-3000:]
    ids = sorted(s.frame_set_id for s in jobs.list_sets(campaign="doc"))
    assert len(ids) == 3, ids
    wait_for(lambda: all((st := jobs.get(i)) is not None and st.state == State.EXTRACTING for i in ids),
             timeout=180, what="three sets held in extracting")
    _kill(w1)
    hold.unlink()
    wait_for(lambda: _doctor(env)[0] == 3, timeout=60, what="the sets older than the stale bound")
    rc, found = _doctor(env)
    assert _kinds(found) == {"stuck_set": set(ids)}, found
    rc, fixed = _doctor(env, "--repair")
    assert rc == 0 and all(p["repaired"] for p in fixed["problems"]), fixed
    assert {jobs.get(i).state for i in ids} == {State.QUEUED}  # type: ignore[union-attr]
    w2 = worker(env, tmp_path / "w2.log", queues="extract,photon", concurrency=1)
    try:
        wait_for(lambda: all(jobs.get(i).state == State.DONE for i in ids), timeout=300,  # type: ignore[union-attr]
                 what="the requeued sets done")
        rc, healthy = _doctor(env)
        assert rc == 0 and healthy["healthy"] and not healthy["problems"], healthy

        # the three other inconsistencies, one set each
        a, b, c = (jobs.get(i) for i in ids)
        assert a is not None and b is not None and c is not None
        store.delete(str(a.result_object_key))
        with get_engine(settings.database.url).begin() as conn:
            mid = conn.execute(text("SELECT id FROM catalogue_measurements WHERE result_key = :k"),
                               {"k": b.result_key}).scalar_one()
            conn.execute(text("DELETE FROM catalogue_phase_versions WHERE measurement_id = :m"), {"m": mid})
            conn.execute(text("DELETE FROM catalogue_measurements WHERE id = :m"), {"m": mid})
        frames = [key for _, key in jobs.frames_of(c.frame_set_id)]
        for key in frames:
            store.delete(key)

        rc, found = _doctor(env)
        kinds = _kinds(found)
        assert rc == 3 and set(kinds) == {"missing_result", "orphan_result", "missing_frames"}, found
        assert kinds["missing_result"] == {a.frame_set_id}
        assert kinds["orphan_result"] == {str(b.result_object_key)}
        assert len(kinds["missing_frames"]) == 1 and next(iter(kinds["missing_frames"])).startswith("hg-test G v")
        # lineage says which frames are gone
        gone_version = next(iter(kinds["missing_frames"])).rsplit("v", 1)[1]
        lin = _cli(env, "lineage", "hg-test", "--channel", "G", "--version", gone_version, "--json")
        assert lin.returncode == 0, lin.stderr
        lin_frames = json.loads(lin.stdout)["frames"]
        assert lin_frames and all(f["missing"] is True for f in lin_frames), lin_frames
        text_out = _cli(env, "lineage", "hg-test", "--channel", "G", "--version", gone_version).stdout
        assert f"{len(lin_frames)} of {len(lin_frames)} frame(s) missing from the store" in text_out, text_out
        assert text_out.count("MISSING from the store") == len(lin_frames), text_out
        others = [_cli(env, "lineage", "hg-test", "--channel", "G", "--version", v, "--json")
                  for v in ("1", "2", "3") if v != gone_version]
        kept = [json.loads(r.stdout)["frames"] for r in others if r.returncode == 0]  # B's version is gone
        assert kept and all(f["missing"] is False for frames in kept for f in frames), kept
        human = _cli(env, "doctor")
        assert human.returncode == 3 and "missing_frames" in human.stdout and "--repair" in human.stdout, human.stdout

        rc, fixed = _doctor(env, "--repair")
        left = [p for p in fixed["problems"] if not p["repaired"]]
        assert rc == 3 and [p["kind"] for p in left] == ["missing_frames"], fixed
        wait_for(lambda: store.exists(str(a.result_object_key)) and jobs.get(a.frame_set_id).state == State.DONE,  # type: ignore[union-attr]
                 timeout=300, what="the missing result made again")
        rc, after = _doctor(env)
        assert rc == 3 and _kinds(after) == {"missing_frames": kinds["missing_frames"]}, after
        with get_engine(settings.database.url).begin() as conn:
            assert conn.execute(text("SELECT count(*) FROM catalogue_measurements WHERE result_key = :k"),
                                {"k": b.result_key}).scalar_one() == 1
    finally:
        w2.stop()
