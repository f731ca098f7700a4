"""Faults inside the workers: a worker process killed mid-extraction, a poison task, a corrupt RAW file."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest
from sqlalchemy import select

from phasecat.services.jobs import DeliveryRow, JobStore
from phasecat.services.stores import open_store
from phasecat.services.worker.app import client_app, queue_lengths
from phasecat.testing.frames import FrameFactory
from phasecat.testing.servers import Process, agent_argv, settings_for, wait_for, worker, worker_ready

pytestmark = [pytest.mark.integration]


def _upload(tmp_path: Path, env: dict[str, str], files: list[Path], cal: Path, name: str = "agent") -> Process:
    p = Process(agent_argv("upload", [str(f) for f in files], extra=["--calibration", str(cal), "--timeout-s", "60"]),
                log=tmp_path / f"{name}.log", env=env).start()
    assert p.proc is not None
    assert p.proc.wait(90) == 0, p.output()
    return p


def _deliveries(jobs: JobStore, task_name: str) -> list[int]:
    with jobs.session() as s:
        return [r.deliveries for r in s.scalars(select(DeliveryRow).where(DeliveryRow.task_name == task_name))]


def test_worker_killed_mid_extraction_is_redelivered_once(tmp_path: Path, distributed_env: dict[str, str],
                                                          frame_factory: FrameFactory) -> None:
    hold = tmp_path / "hold"
    hold.write_text("hold the first delivery")
    env = dict(distributed_env, PHASECAT_TEST_HOLD_FILE=str(hold))
    w = worker(env, tmp_path / "worker.log", concurrency=1)
    try:
        wait_for(lambda: worker_ready(w), timeout=60, what="worker ready")
        ws = frame_factory.write_set(tmp_path / "in", "kill", seed=11)
        _upload(tmp_path, env, ws.frames, frame_factory.write_calibration(tmp_path / "rig.json"))
        s = settings_for(env)
        jobs = JobStore(s.database.url)
        st = wait_for(lambda: next((x for x in jobs.list_sets(campaign="c1") if x.state == "extracting"), None),
                      timeout=60, what=f"extraction to start\n{w.output()[-2000:]}")
        assert st.worker_pid and st.worker_pid != w.pid, "the pool process, not the worker's main process"
        os.kill(st.worker_pid, signal.SIGKILL)
        hold.unlink()
        done = wait_for(lambda: (x := jobs.get(st.frame_set_id)) is not None and x.state == "done" and x,
                        timeout=60, what=f"redelivered extraction to finish\n{w.output()[-3000:]}")
        assert done.attempts == 2, done
        assert _deliveries(jobs, "phasecat.extract") == [2]
        results = list(open_store(s.store.url).list_keys("results/extraction/"))
        assert results == [done.result_object_key], "exactly one result object"
        assert w.alive()
    finally:
        w.stop()


def test_poison_task_fails_after_the_delivery_cap(tmp_path: Path, distributed_env: dict[str, str]) -> None:
    s = settings_for(distributed_env)
    jobs = JobStore(s.database.url)
    jobs.ensure_set("c1:poison:0", campaign="c1", medium="test-milk", frames_expected=1)
    w = worker(distributed_env, tmp_path / "worker.log", concurrency=1)
    try:
        wait_for(lambda: worker_ready(w), timeout=60, what="worker ready")
        app = client_app(s)
        app.send_task("phasecat.test.poison", args=[{"frame_set_id": "c1:poison:0"}], queue="extract")
        st = wait_for(lambda: (x := jobs.get("c1:poison:0")) is not None and x.state == "failed" and x,
                      timeout=90, what=f"poison task to be failed\n{w.output()[-3000:]}")
        assert "redelivery cap" in (st.reason or ""), st.reason
        cap = s.worker.max_deliveries
        assert _deliveries(jobs, "phasecat.test.poison") == [cap + 1]
        # it is not looping: the queue is empty and the count stays put
        wait_for(lambda: queue_lengths(app, ("extract",))["extract"] == 0, timeout=10, what="empty queue")
        import time

        time.sleep(2.0)
        assert _deliveries(jobs, "phasecat.test.poison") == [cap + 1]
        assert w.alive()
    finally:
        w.stop()


def test_corrupt_raw_fails_its_set_only(tmp_path: Path, distributed_env: dict[str, str],
                                        frame_factory: FrameFactory) -> None:
    incoming = tmp_path / "in"
    good = [frame_factory.write_set(incoming, f"good{i}", seed=20 + i) for i in range(2)]
    bad = frame_factory.write_set(incoming, "bad", seed=30, corrupt=True)
    w = worker(distributed_env, tmp_path / "worker.log", concurrency=2)
    try:
        wait_for(lambda: worker_ready(w), timeout=60, what="worker ready")
        files = [f for ws in (*good, bad) for f in ws.frames]
        _upload(tmp_path, distributed_env, files, frame_factory.write_calibration(tmp_path / "rig.json"))
        jobs = JobStore(settings_for(distributed_env).database.url)
        wait_for(lambda: sum(jobs.counts(campaign="c1").get(k, 0) for k in ("done", "failed")) == 3, timeout=60,
                 what=f"all sets finished\n{w.output()[-3000:]}")
        by_name = {x.frame_set_id.split(":")[1].split("/")[-1]: x for x in jobs.list_sets(campaign="c1")}
        assert by_name["good0"].state == "done" and by_name["good1"].state == "done"
        failed = by_name["bad"]
        assert failed.state == "failed"
        assert failed.reason and "bad_e0.dng" in failed.reason, failed.reason
        assert "Traceback" not in failed.reason
    finally:
        w.stop()
