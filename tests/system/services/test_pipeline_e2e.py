"""End to end: DNG frames dropped in a watched folder come out as extraction results in the object store.

Real processes: ``phasecat capture-agent watch`` and ``phasecat worker`` (prefork), with
redis-server + versitygw (distributed) or nothing at all (embedded).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from phasecat.schemas import ExtractionResult
from phasecat.services.jobs import JobStore
from phasecat.services.stores import open_store
from phasecat.testing.frames import FrameFactory
from phasecat.testing.servers import (
    Process,
    agent_argv,
    free_port,
    http_get,
    settings_for,
    wait_for,
    worker,
    worker_ready,
)

pytestmark = [pytest.mark.integration]


def _metric(text: str, name: str, *labels: str) -> float:
    """Sum of the samples of ``name`` whose label set contains every one of ``labels`` (``k="v"``)."""
    total = 0.0
    for line in text.splitlines():
        if line.startswith(name) and not line.startswith("#"):
            m = re.match(rf"^{re.escape(name)}(\{{[^}}]*\}})? (\S+)$", line)
            if m and all(lab in (m.group(1) or "") for lab in labels):
                total += float(m.group(2))
    return total


def _run_campaign(tmp_path: Path, env: dict[str, str], frame_factory: FrameFactory, n_sets: int) -> list:
    incoming = tmp_path / "incoming"
    incoming.mkdir()
    cal = frame_factory.write_calibration(tmp_path / "rig.json")
    wport, aport = free_port(), free_port()
    w = worker(env, tmp_path / "worker.log", concurrency=2, extra_args=["--metrics-port", str(wport)])
    agent = Process(
        agent_argv("watch", [str(incoming)], extra=["--calibration", str(cal), "--settle-s", "0.3", "--poll-s", "0.2",
                                                    "--metrics-port", str(aport)]),
        log=tmp_path / "agent.log", env=env,
    ).start()
    try:
        wait_for(lambda: worker_ready(w), timeout=60, what="worker ready")
        written = [frame_factory.write_set(incoming, f"set{i:02d}", seed=i) for i in range(n_sets)]
        s = settings_for(env)
        jobs = JobStore(s.database.url)
        wait_for(lambda: jobs.counts(campaign="c1").get("done", 0) == n_sets, timeout=90,
                 what=f"{n_sets} sets done; agent log:\n{agent.output()[-2000:]}\nworker log:\n{w.output()[-2000:]}")
        store = open_store(s.store.url)
        # every frame stored once under its content hash, with the bytes that are on disk
        frame_keys = list(store.list_keys("frames/"))
        assert len(frame_keys) == 2 * n_sets
        for ws in written:
            for p in ws.frames:
                import hashlib

                sha = hashlib.sha256(p.read_bytes()).hexdigest()
                assert store.get_verified(f"frames/{sha[:2]}/{sha}", sha) == p.read_bytes()
        results = list(store.list_keys("results/extraction/"))
        assert len(results) == n_sets, results
        sets = jobs.list_sets(campaign="c1")
        assert {st.result_object_key for st in sets} == set(results)
        for key in results:
            r = ExtractionResult.model_validate_json(store.get_bytes(key))
            assert r.frame_set_id in {st.frame_set_id for st in sets}
            assert r.result_key is not None and key.endswith(r.result_key + ".json")
            assert {t.channel.value for t in r.channels} == {"R", "G", "B"}
        for st in sets:
            assert st.frames_uploaded == 2 and st.frames_expected == 2, st
            assert st.captured_at and st.queued_at and st.started_at and st.finished_at
        # /metrics on the worker (merged over the prefork processes) and on the agent
        wm = http_get(f"http://127.0.0.1:{wport}/metrics")
        assert _metric(wm, "phasecat_task_duration_seconds_count", 'task="phasecat.extract"', 'outcome="success"') == n_sets
        assert 'le="120.0"' in wm, "task-duration buckets must reach the hard time limit (120 s here)"
        assert re.search(r'phasecat_queue_length\{queue="extract"\} 0\.0', wm), wm[-1500:]
        am = http_get(f"http://127.0.0.1:{aport}/metrics")
        assert _metric(am, "phasecat_agent_frames_uploaded_total") == 2 * n_sets
        assert _metric(am, "phasecat_agent_bytes_uploaded_total") == sum(p.stat().st_size for ws in written for p in ws.frames)
        assert _metric(am, "phasecat_agent_outbox_depth", 'kind="frames_pending_upload"') == 0
        ids = {st.frame_set_id for st in sets}
        for text in (wm, am):
            for labels in re.findall(r"^phasecat_\w+\{([^}]*)\}", text, flags=re.M):
                pairs = dict(re.findall(r'(\w+)="([^"]*)"', labels))
                assert set(pairs) <= {"task", "outcome", "reason", "kind", "queue", "le", "dependency"}, labels
                assert not set(pairs.values()) & ids, f"ids must never be labels: {labels}"
    finally:
        agent.stop()
        w.stop()
    # nothing was deleted from the rig's folder
    assert len(list(incoming.glob("*.dng"))) == 2 * n_sets
    return sets


def test_end_to_end_s3_and_redis(tmp_path: Path, distributed_env: dict[str, str], frame_factory: FrameFactory) -> None:
    _run_campaign(tmp_path, distributed_env, frame_factory, n_sets=3)


def test_end_to_end_embedded(tmp_path: Path, embedded_env: dict[str, str], frame_factory: FrameFactory) -> None:
    env = dict(embedded_env, PHASECAT_PUBLISH="draft")
    assert settings_for(env).embedded
    sets = _run_campaign(tmp_path, env, frame_factory, n_sets=3)
    # each result went into the catalogue as a draft version of the medium, per channel
    from phasecat.services.catalogue.publish import publish_extraction_result

    for st in sets:
        assert st.published and st.published.startswith("test-milk draft: R v"), st.published
    store = open_store(settings_for(env).store.url)
    again = publish_extraction_result(ExtractionResult.model_validate_json(store.get_bytes(sets[0].result_object_key)),
                                      database_url=settings_for(env).database.url, status="draft")
    assert [v.created for v in again] == [False, False, False], "already published by the worker"


def test_status_command_lists_states(tmp_path: Path, embedded_env: dict[str, str]) -> None:
    import subprocess
    import sys

    from phasecat.testing.servers import ROOT

    s = settings_for(embedded_env)
    jobs = JobStore(s.database.url)
    jobs.ensure_set("c9:a:1", campaign="c9", medium="m", frames_expected=2)
    jobs.ensure_set("c9:b:2", campaign="c9", medium="m", frames_expected=2)
    jobs.fail("c9:b:2", "extraction of frame set c9:b:2 failed: b_e0.dng: truncated RAW")
    out = subprocess.run([sys.executable, "-m", "phasecat.services.cli", "status", "--campaign", "c9", "--json"],
                         env=embedded_env, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["counts"] == {"captured": 1, "failed": 1}
    by_id = {d["frame_set_id"]: d for d in data["frame_sets"]}
    assert by_id["c9:b:2"]["reason"].endswith("truncated RAW")
    text = subprocess.run([sys.executable, "-m", "phasecat.services.cli", "status", "--campaign", "c9"],
                          env=embedded_env, cwd=ROOT, capture_output=True, text=True, timeout=60).stdout
    assert "failed" in text and "truncated RAW" in text
