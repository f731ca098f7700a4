"""A store outage longer than a handful of retries: retried over the horizon, then parked and requeued.

The worker retries a transient error (store, broker or database unreachable) for
``PHASECAT_TRANSIENT_RETRY_HORIZON_S`` from its first failure, the reason in ``phasecat status``; past
the horizon the set parks as ``failed (transient)`` and ``phasecat requeue --transient`` runs it again,
while a set failed for a permanent cause (a corrupt RAW) stays failed.  The horizon and the backoff are
made small here so that an outage outlasting the five retries of a fixed budget takes seconds.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from phasecat.services.jobs import JobStore
from phasecat.services.requeue import requeue
from phasecat.testing import servers
from phasecat.testing.frames import FrameFactory
from phasecat.testing.servers import VersityGW, wait_for
from tests.integration.services.test_pipeline_faults import _upload

#: retries a fixed budget allowed before giving up (the outage below outlasts them)
OLD_RETRY_BUDGET = 5


def _cli(env: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "phasecat.services.cli", *args], env=env, capture_output=True,
                          text=True, timeout=120)


def _retry_number(reason: str | None) -> int:
    m = re.search(r"\(retry (\d+),", reason or "")
    return int(m.group(1)) if m else 0


def _held_in_extraction(tmp_path: Path, env: dict[str, str], hold: Path, frame_factory: FrameFactory,
                        jobs: JobStore, name: str, seed: int) -> str:
    """Upload a set while the store is up and hold its extraction until the caller stops the store."""
    hold.write_text("hold")
    ws = frame_factory.write_set(tmp_path / "in", name, seed=seed)
    _upload(tmp_path, env, ws.frames, frame_factory.write_calibration(tmp_path / "rig.json"), name)
    st = wait_for(lambda: next((x for x in jobs.list_sets(campaign="c1")
                                if f"/{name}:" in x.frame_set_id and x.state == "extracting"), None),
                  timeout=60, what="the extraction to start")
    return str(st.frame_set_id)


@pytest.mark.integration
def test_store_outage_beyond_the_old_budget_is_retried_until_the_store_returns(
        tmp_path: Path, distributed_env: dict[str, str], s3_server: VersityGW, frame_factory: FrameFactory) -> None:
    hold = tmp_path / "hold"
    env = dict(distributed_env, PHASECAT_TEST_HOLD_FILE=str(hold), PHASECAT_TRANSIENT_RETRY_HORIZON_S="300",
               PHASECAT_RETRY_BACKOFF_MAX_S="0.2", PHASECAT_STORE_TIMEOUT_S="1")
    w = servers.worker(env, tmp_path / "worker.log", concurrency=1)
    try:
        wait_for(lambda: servers.worker_ready(w), timeout=60, what="worker ready")
        jobs = JobStore(servers.settings_for(env).database.url)
        fsid = _held_in_extraction(tmp_path, env, hold, frame_factory, jobs, "outage", seed=61)
        s3_server.stop()
        hold.unlink()
        # more retries than a fixed budget of five allowed, the reason visible in `phasecat status` meanwhile
        wait_for(lambda: _retry_number((x := jobs.get(fsid)) and x.reason) > OLD_RETRY_BUDGET + 1, timeout=120,
                 what=f"more than {OLD_RETRY_BUDGET} retries\n{w.output()[-3000:]}")
        shown = _cli(env, "status", "--set", fsid)
        assert shown.returncode == 0, shown.stderr
        assert "retrying in" in shown.stdout and "transient" in shown.stdout and "unreachable" in shown.stdout, \
            shown.stdout
        st = jobs.get(fsid)
        assert st is not None and st.state not in ("failed", "done"), st
        s3_server.start()
        done = wait_for(lambda: (x := jobs.get(fsid)) is not None and x.state in ("done", "failed") and x,
                        timeout=120, what=f"the set to finish once the store is back\n{w.output()[-3000:]}")
        assert done.state == "done", done.reason
        assert done.reason is None
    finally:
        w.stop()


@pytest.mark.integration
def test_past_the_horizon_a_set_parks_as_transient_and_requeue_publishes_it(
        tmp_path: Path, distributed_env: dict[str, str], s3_server: VersityGW, frame_factory: FrameFactory) -> None:
    hold = tmp_path / "hold"
    env = dict(distributed_env, PHASECAT_TEST_HOLD_FILE=str(hold), PHASECAT_TRANSIENT_RETRY_HORIZON_S="3",
               PHASECAT_RETRY_BACKOFF_MAX_S="0.2", PHASECAT_STORE_TIMEOUT_S="1", PHASECAT_PUBLISH="published")
    w = servers.worker(env, tmp_path / "worker.log", concurrency=1)
    try:
        wait_for(lambda: servers.worker_ready(w), timeout=60, what="worker ready")
        jobs = JobStore(servers.settings_for(env).database.url)
        # a corrupt RAW: a permanent cause, failed at once
        bad = frame_factory.write_set(tmp_path / "in", "bad", seed=62, corrupt=True)
        _upload(tmp_path, env, bad.frames, frame_factory.write_calibration(tmp_path / "rig.json"), "bad")
        bad_st = wait_for(lambda: next((x for x in jobs.list_sets(campaign="c1") if x.state == "failed"), None),
                          timeout=60, what=f"the corrupt set to fail\n{w.output()[-3000:]}")
        fsid = _held_in_extraction(tmp_path, env, hold, frame_factory, jobs, "parked", seed=63)
        s3_server.stop()
        hold.unlink()
        parked = wait_for(lambda: (x := jobs.get(fsid)) is not None and x.state == "failed" and x, timeout=120,
                          what=f"the set to park after the horizon\n{w.output()[-3000:]}")
        assert parked.reason and "PHASECAT_TRANSIENT_RETRY_HORIZON_S" in parked.reason, parked.reason
        assert jobs.failure_kinds() == {fsid: "transient", bad_st.frame_set_id: "permanent"}
        shown = _cli(env, "status", "--campaign", "c1")
        assert shown.returncode == 0, shown.stderr
        line = next(ln for ln in shown.stdout.splitlines() if ln.startswith(fsid))
        assert "failed (transient)" in line, shown.stdout
        assert "failed (permanent)" in next(ln for ln in shown.stdout.splitlines()
                                            if ln.startswith(bad_st.frame_set_id))
        s3_server.start()
        out = _cli(env, "requeue", "--campaign", "c1", "--transient", "--json")
        assert out.returncode == 0, out.stderr
        report = json.loads(out.stdout)
        assert report["requeued"] == 1
        actions = {i["frame_set_id"]: i["action"] for i in report["items"]}
        assert actions == {fsid: "requeued", bad_st.frame_set_id: "skipped"}
        done = wait_for(lambda: (x := jobs.get(fsid)) is not None and x.state in ("done", "failed") and x,
                        timeout=120, what=f"the requeued set to finish\n{w.output()[-3000:]}")
        assert done.state == "done", done.reason
        assert done.published and "published" in done.published, done
        assert jobs.failure_kinds() == {bad_st.frame_set_id: "permanent"}
        still = jobs.get(bad_st.frame_set_id)
        assert still is not None and still.state == "failed"
    finally:
        w.stop()


@pytest.mark.integration
def test_embedded_mode_parks_and_requeue_wait_runs_it_with_its_own_worker(
        tmp_path: Path, embedded_env: dict[str, str], frame_factory: FrameFactory) -> None:
    """No server: a dependency down (a fault hook raising TransientError) past the horizon parks the set;
    ``phasecat requeue --transient --wait`` starts an embedded worker and the set is done."""
    down = tmp_path / "down"
    down.write_text("the dependency is down while this file exists")
    env = dict(embedded_env, PHASECAT_TEST_TRANSIENT_FILE=str(down), PHASECAT_TRANSIENT_RETRY_HORIZON_S="2",
               PHASECAT_RETRY_BACKOFF_MAX_S="0.2")
    w = servers.worker(env, tmp_path / "worker.log", concurrency=1)
    jobs = JobStore(servers.settings_for(env).database.url)
    try:
        wait_for(lambda: servers.worker_ready(w), timeout=90, what="worker ready")
        ws = frame_factory.write_set(tmp_path / "in", "emb", seed=64)
        _upload(tmp_path, env, ws.frames, frame_factory.write_calibration(tmp_path / "rig.json"), "emb")
        parked = wait_for(lambda: next((x for x in jobs.list_sets(campaign="c1") if x.state == "failed"), None),
                          timeout=120, what=f"the set to park\n{w.output()[-3000:]}")
        assert "dependency is down" in (parked.reason or ""), parked.reason
        assert jobs.failure_kinds() == {parked.frame_set_id: "transient"}
    finally:
        w.stop()
    down.unlink()  # the dependency is back
    out = _cli(env, "requeue", "--transient", "--wait", "--timeout-s", "120", "--json")
    assert out.returncode == 0, out.stdout + out.stderr
    assert json.loads(out.stdout)["states"] == {parked.frame_set_id: "done"}
    done = jobs.get(parked.frame_set_id)
    assert done is not None and done.state == "done" and done.attempts >= 2, done


def test_requeue_takes_only_what_it_is_asked_for(tmp_path: Path) -> None:
    """Selection and state, without a broker: the sender records what it is given."""
    jobs = JobStore(f"sqlite:///{tmp_path}/jobs.sqlite")
    for fsid, kind in (("c:a", "transient"), ("c:b", "permanent"), ("d:c", "transient")):
        jobs.ensure_set(fsid, campaign=fsid.split(":")[0], medium="m", frames_expected=1)
        jobs.fail(fsid, "x", kind=kind, task=("phasecat.extract", "extract", json.dumps({"frame_set_id": fsid})))
    jobs.ensure_set("c:ok", campaign="c", medium="m", frames_expected=1)
    sent: list[tuple[str, object, str]] = []

    def send(name: str, payload: object, queue: str) -> None:
        sent.append((name, payload, queue))

    dry = requeue(jobs, send=send, campaign="c", transient_only=True, dry_run=True)
    assert [(i.frame_set_id, i.action) for i in dry.items] == [("c:a", "would requeue"), ("c:b", "skipped")]
    assert sent == [] and jobs.get("c:a").state == "failed"  # type: ignore[union-attr]
    report = requeue(jobs, send=send, campaign="c", transient_only=True)
    assert report.requeued == ["c:a"]
    assert sent == [("phasecat.extract", {"frame_set_id": "c:a"}, "extract")]
    a = jobs.get("c:a")
    assert a is not None and a.state == "queued" and a.finished_at is None
    assert jobs.failure_kinds() == {"c:b": "permanent", "d:c": "transient"}
    # named sets are taken whatever their kind; a set that is not failed is reported, not touched
    named = requeue(jobs, send=send, frame_set_ids=["c:b", "c:ok", "nope"])
    assert [(i.frame_set_id, i.action) for i in named.items] == [("c:b", "requeued"), ("c:ok", "skipped"),
                                                                ("nope", "skipped")]
    assert jobs.get("c:ok").state == "captured"  # type: ignore[union-attr]

    def broken(name: str, payload: object, queue: str) -> None:
        raise ConnectionError("broker down")

    with pytest.raises(ConnectionError):
        requeue(jobs, send=broken, frame_set_ids=["d:c"])
    d = jobs.get("d:c")
    assert d is not None and d.state == "failed" and jobs.failure_kinds(["d:c"]) == {"d:c": "transient"}


@pytest.mark.slow
def test_a_retry_the_broker_cannot_take_puts_the_task_back(
        tmp_path: Path, distributed_env: dict[str, str], redis_server: servers.RedisServer,
        frame_factory: FrameFactory) -> None:
    """A transient error while the broker cannot be reached either (Redis stopped with SIGSTOP: connections
    hang, as behind a partition).  Celery's retry could not be sent and the task was dropped, its set left
    ``extracting`` for ever; now the task goes back to the broker and the set is done once both are back."""
    hold, down = tmp_path / "hold", tmp_path / "down"
    hold.write_text("held in extracting while this file exists")
    down.write_text("the dependency is down while this file exists")
    env = dict(distributed_env, PHASECAT_TEST_HOLD_FILE=str(hold), PHASECAT_TEST_TRANSIENT_FILE=str(down),
               PHASECAT_TASK_SOFT_TIME_LIMIT_S="100", PHASECAT_TASK_TIME_LIMIT_S="110",
               PHASECAT_VISIBILITY_TIMEOUT_S="120")
    w = servers.worker(env, tmp_path / "worker.log", concurrency=1)
    jobs = JobStore(servers.settings_for(env).database.url)
    assert redis_server.process is not None
    pid = redis_server.process.pid
    try:
        wait_for(lambda: servers.worker_ready(w), timeout=90, what="worker ready")
        ws = frame_factory.write_set(tmp_path / "in", "nobroker", seed=66)
        _upload(tmp_path, env, ws.frames, frame_factory.write_calibration(tmp_path / "rig.json"), "nb")
        st = wait_for(lambda: next((x for x in jobs.list_sets(campaign="c1") if x.state == "extracting"), None),
                      timeout=60, what=f"the set held in extracting\n{w.output()[-3000:]}")
        os.kill(pid, signal.SIGSTOP)
        try:
            hold.unlink()  # the extraction meets the transient error; its retry cannot reach the broker
            # Celery's trace logs the reject of a task whose retry could not be sent ("reject requeue=…")
            wait_for(lambda: "reject requeue=" in w.output(), timeout=90, what=f"the retry to fail\n{w.output()[-3000:]}")
        finally:
            os.kill(pid, signal.SIGCONT)
        down.unlink()
        done = wait_for(lambda: (x := jobs.get(st.frame_set_id)) is not None and x.state == "done" and x, timeout=240,
                        interval=0.5, what=f"the set done once the broker is back\n{w.output()[-3000:]}")
        assert done.result_key, done
    finally:
        hold.unlink(missing_ok=True)
        down.unlink(missing_ok=True)
        w.stop()
