"""The capture-agent SIGKILLed with frames in its outbox (nothing lost, nothing uploaded twice); a full disk."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from phasecat.testing.frames import FrameFactory
from phasecat.testing.servers import VersityGW, wait_for, worker_ready
from tests.integration.services.test_pipeline_outages import (
    _agent,
    _check_exactly_once,
    _outbox,
    _setup,
    _wait_done,
)

pytestmark = [pytest.mark.integration]


def test_agent_killed_with_frames_in_outbox(tmp_path: Path, distributed_env: dict[str, str], s3_server: VersityGW,
                                            frame_factory: FrameFactory) -> None:
    incoming, cal, w = _setup(tmp_path, distributed_env, frame_factory)
    s3_server.stop()
    agent = _agent(tmp_path, distributed_env, incoming, cal)
    try:
        wait_for(lambda: worker_ready(w), timeout=60, what="worker ready")
        written = [frame_factory.write_set(incoming, f"k{i}", seed=60 + i) for i in range(2)]
        box = _outbox(distributed_env)
        wait_for(lambda: len(box.all_frames()) == 4, timeout=30, what=f"frames in the outbox\n{agent.output()[-2000:]}")
        box.close()
        agent.stop(signal.SIGKILL)
        # one more set arrives while the agent is dead
        written.append(frame_factory.write_set(incoming, "k2", seed=62))
        s3_server.start()
        agent = _agent(tmp_path, distributed_env, incoming, cal, name="agent2")
        _wait_done(distributed_env, 3, agent, w)
        _check_exactly_once(distributed_env, written)
    finally:
        agent.stop()
        w.stop()


def test_full_disk_stops_the_agent_loudly(tmp_path: Path, distributed_env: dict[str, str],
                                          frame_factory: FrameFactory) -> None:
    """The outbox cannot grow (a file-size limit, as a full disk): the agent stops, names the file, deletes nothing."""
    from phasecat.testing.servers import Process, agent_argv

    files = [f for i in range(30) for f in frame_factory.write_set(tmp_path / "in", f"f{i:02d}", seed=200 + i).frames]
    cal = frame_factory.write_calibration(tmp_path / "rig.json")
    agent = Process(agent_argv("upload", [str(f) for f in files], extra=["--calibration", str(cal), "--no-status"]),
                    log=tmp_path / "agent.log", env=distributed_env, file_size_limit=160 * 1024).start()
    assert agent.proc is not None
    assert agent.proc.wait(60) == 1, agent.output()[-2000:]  # it ran and had to stop
    out = agent.output()
    # ENOSPC reads "database or disk is full", the file-size limit's EFBIG "disk I/O error"
    assert "STOPPED" in out and "not taken: cannot write the outbox" in out, out[-2000:]
    assert ".dng" in out.split("STOPPED", 1)[1].splitlines()[0], "the frame is named"
    assert all(f.exists() for f in files), "nothing deleted from the rig's folder"
