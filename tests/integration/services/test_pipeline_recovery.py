"""A worker killed with SIGKILL (main process and pool at once) loses no task: in embedded mode the next
worker runs what it held at start-up; with Redis, another worker runs it once the visibility timeout passed."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

from phasecat.services.config import PhasecatSettings
from phasecat.services.jobs import FrameSetStatus, JobStore
from phasecat.testing.frames import FrameFactory
from phasecat.testing.servers import settings_for, wait_for, worker, worker_ready
from tests.integration.services.test_pipeline_faults import _upload

pytestmark = [pytest.mark.integration]


def _kill_mid_extraction(tmp_path: Path, env: dict[str, str], frame_factory: FrameFactory) -> JobStore:
    """Upload one set, hold its extraction (state ``extracting``) and SIGKILL the worker's whole group."""
    hold = tmp_path / "hold"
    hold.write_text("hold the extraction until the worker is killed")
    written = frame_factory.write_set(tmp_path / "in", "k0", seed=61)
    w = worker(dict(env, PHASECAT_TEST_HOLD_FILE=str(hold)), tmp_path / "worker.log", concurrency=1)
    jobs = JobStore(settings_for(env).database.url)
    try:
        wait_for(lambda: worker_ready(w), timeout=90, what="worker ready")
        _upload(tmp_path, env, written.frames, frame_factory.write_calibration(tmp_path / "rig.json"))
        wait_for(lambda: [s.state for s in jobs.list_sets(campaign="c1")] == ["extracting"], timeout=90,
                 what=f"the extraction to start\n{w.output()[-2000:]}")
        os.killpg(w.pid, signal.SIGKILL)  # the main process and its pool child, at once: nothing can ack
        assert w.proc is not None
        w.proc.wait(10)
    finally:
        w.stop()
        hold.unlink()
    return jobs


def _restart_until_done(tmp_path: Path, env: dict[str, str], jobs: JobStore) -> tuple[FrameSetStatus, str]:
    again = worker(env, tmp_path / "worker-2.log", concurrency=1)
    try:
        wait_for(lambda: worker_ready(again), timeout=90, what="restarted worker ready")
        done = wait_for(lambda: (s := jobs.list_sets(campaign="c1")) and s[0].state == "done" and s[0], timeout=150,
                        what=f"the held extraction to run again\n{again.output()[-3000:]}")
        return done, again.output()
    finally:
        again.stop()


def test_a_sigkilled_embedded_worker_runs_its_task_after_restart(tmp_path: Path, embedded_env: dict[str, str],
                                                                 frame_factory: FrameFactory) -> None:
    jobs = _kill_mid_extraction(tmp_path, embedded_env, frame_factory)
    done, log = _restart_until_done(tmp_path, embedded_env, jobs)
    assert done.attempts == 2, "the killed attempt and the one after the restart"
    assert "queued again" in log


def test_default_visibility_timeout_is_short_but_above_the_hard_limit() -> None:
    s = PhasecatSettings()
    assert s.worker.task_soft_time_limit_s < s.worker.task_time_limit_s < s.broker.visibility_timeout_s <= 900, (
        "a task whose worker died waits the visibility timeout before it runs again"
    )


@pytest.mark.slow
def test_a_killed_distributed_worker_s_task_runs_after_the_visibility_timeout(
    tmp_path: Path, distributed_env: dict[str, str], frame_factory: FrameFactory
) -> None:
    env = dict(distributed_env, PHASECAT_TASK_SOFT_TIME_LIMIT_S="8", PHASECAT_TASK_TIME_LIMIT_S="10",
               PHASECAT_VISIBILITY_TIMEOUT_S="15")
    jobs = _kill_mid_extraction(tmp_path, env, frame_factory)
    done, _ = _restart_until_done(tmp_path, env, jobs)
    assert done.attempts == 2, "redelivered by Redis once the visibility timeout passed"
