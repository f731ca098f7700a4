"""Time limits end a task as failed; ``phasecat worker --drain`` exits once its queues are empty."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from phasecat.services.jobs import JobStore
from phasecat.testing.frames import FrameFactory
from phasecat.testing.servers import Process, agent_argv, settings_for, wait_for, worker, worker_ready

pytestmark = [pytest.mark.integration]


def _upload(tmp_path: Path, env: dict[str, str], files: list[Path], cal: Path) -> None:
    p = Process(agent_argv("upload", [str(f) for f in files], extra=["--calibration", str(cal), "--timeout-s", "60"]),
                log=tmp_path / "agent.log", env=env).start()
    assert p.proc is not None and p.proc.wait(90) == 0, p.output()


def test_soft_time_limit_fails_the_set(tmp_path: Path, embedded_env: dict[str, str], frame_factory: FrameFactory) -> None:
    hold = tmp_path / "hold"
    hold.write_text("longer than the time limit")
    env = dict(embedded_env, PHASECAT_TEST_HOLD_FILE=str(hold), PHASECAT_TASK_SOFT_TIME_LIMIT_S="2",
               PHASECAT_TASK_TIME_LIMIT_S="6", PHASECAT_VISIBILITY_TIMEOUT_S="30")
    ws = frame_factory.write_set(tmp_path / "in", "slow", seed=90)
    _upload(tmp_path, env, ws.frames, frame_factory.write_calibration(tmp_path / "rig.json"))
    w = worker(env, tmp_path / "worker.log", concurrency=1)
    try:
        wait_for(lambda: worker_ready(w), timeout=60, what="worker ready")
        jobs = JobStore(settings_for(env).database.url)
        st = wait_for(lambda: next((x for x in jobs.list_sets(campaign="c1") if x.state == "failed"), None),
                      timeout=60, what=f"the set to fail on its time limit\n{w.output()[-2000:]}")
        assert st.reason == "time limit: ran longer than 2 s", st.reason
    finally:
        hold.unlink(missing_ok=True)
        w.stop()


def test_worker_drain_exits_when_the_queue_is_empty(tmp_path: Path, embedded_env: dict[str, str],
                                                    frame_factory: FrameFactory) -> None:
    sets = [frame_factory.write_set(tmp_path / "in", f"d{i}", seed=95 + i) for i in range(2)]
    _upload(tmp_path, embedded_env, [f for ws in sets for f in ws.frames], frame_factory.write_calibration(tmp_path / "rig.json"))
    w = worker(embedded_env, tmp_path / "worker.log", concurrency=1, extra_args=["--drain", "--drain-idle-s", "1"])
    assert w.proc is not None
    assert w.proc.wait(120) == 0, w.output()[-2000:]
    jobs = JobStore(settings_for(embedded_env).database.url)
    assert jobs.counts(campaign="c1") == {"done": 2}


def test_hard_time_limit_fails_the_set_and_keeps_it_requeueable(tmp_path: Path, embedded_env: dict[str, str],
                                                                frame_factory: FrameFactory) -> None:
    """A pool process stuck past its soft limit (as in a write to an unreachable database) is killed at the
    hard limit; its set must end failed (time_limit), not extracting, and run again on ``phasecat requeue``."""
    stall = tmp_path / "stall"
    stall.write_text("stuck through the soft limit")
    env = dict(embedded_env, PHASECAT_TEST_STALL_FILE=str(stall), PHASECAT_TASK_SOFT_TIME_LIMIT_S="2",
               PHASECAT_TASK_TIME_LIMIT_S="4", PHASECAT_VISIBILITY_TIMEOUT_S="30")
    ws = frame_factory.write_set(tmp_path / "in", "stuck", seed=91)
    _upload(tmp_path, env, ws.frames, frame_factory.write_calibration(tmp_path / "rig.json"))
    w = worker(env, tmp_path / "worker.log", concurrency=1)
    try:
        wait_for(lambda: worker_ready(w), timeout=60, what="worker ready")
        jobs = JobStore(settings_for(env).database.url)
        st = wait_for(lambda: next((x for x in jobs.list_sets(campaign="c1") if x.state == "failed"), None),
                      timeout=60, what=f"the set to fail on its hard time limit\n{w.output()[-2000:]}")
        assert st.reason == "time limit: killed after 4 s (hard limit)", st.reason
        assert jobs.failure_kinds([st.frame_set_id]) == {st.frame_set_id: "time_limit"}
        assert [p.task_name for p in jobs.parked(st.frame_set_id)] == ["phasecat.extract"]
        stall.unlink()
        rq = Process([sys.executable, "-m", "phasecat.services.cli", "requeue", st.frame_set_id],
                     log=tmp_path / "requeue.log", env=env).start()
        assert rq.proc is not None and rq.proc.wait(60) == 0, rq.output()
        wait_for(lambda: jobs.counts(campaign="c1") == {"done": 1}, timeout=60,
                 what=f"the requeued set done\n{w.output()[-2000:]}")
    finally:
        stall.unlink(missing_ok=True)
        w.stop()
