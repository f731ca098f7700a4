"""Outages around the capture-agent: the S3 server down, the broker down, the agent itself killed.

In every case each frame must reach the store exactly once with its checksum
verified, and every frame set must be extracted exactly once.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from phasecat.services.agent.outbox import Outbox
from phasecat.services.jobs import JobStore
from phasecat.services.keys import frame_key
from phasecat.services.stores import open_store
from phasecat.testing.frames import FrameFactory, WrittenSet
from phasecat.testing.servers import (
    Process,
    RedisServer,
    VersityGW,
    agent_argv,
    settings_for,
    wait_for,
    worker,
    worker_ready,
)

pytestmark = [pytest.mark.integration]


def _agent(tmp_path: Path, env: dict[str, str], incoming: Path, cal: Path, name: str = "agent") -> Process:
    return Process(agent_argv("watch", [str(incoming)], extra=["--calibration", str(cal), "--settle-s", "0.3",
                                                               "--poll-s", "0.2"]),
                   log=tmp_path / f"{name}.log", env=env).start()


def _setup(tmp_path: Path, env: dict[str, str], frame_factory: FrameFactory) -> tuple[Path, Path, Process]:
    """The agent's folder, the rig calibration file and a started worker (two processes)."""
    incoming = tmp_path / "in"
    incoming.mkdir()
    cal = frame_factory.write_calibration(tmp_path / "rig.json")
    return incoming, cal, worker(env, tmp_path / "worker.log", concurrency=2)


def _outbox(env: dict[str, str]) -> Outbox:
    return Outbox(Path(env["PHASECAT_DATA_DIR"]) / "agent" / "outbox-rig-1.sqlite")


def _check_exactly_once(env: dict[str, str], written: list[WrittenSet]) -> None:
    s = settings_for(env)
    store = open_store(s.store.url)
    files = [p for ws in written for p in ws.frames]
    keys = list(store.list_keys("frames/"))
    assert len(keys) == len(files), f"{len(keys)} stored objects for {len(files)} frames"
    for p in files:
        data = p.read_bytes()
        sha = hashlib.sha256(data).hexdigest()
        assert store.get_verified(frame_key(sha), sha) == data
        assert store.stat(frame_key(sha)).sha256 == sha
    box = _outbox(env)
    rows = box.all_frames()
    assert len(rows) == len(files), "one outbox entry per frame"
    assert all(r.state == "stored" for r in rows)
    assert [r.uploads for r in rows] == [1] * len(files), "each frame's bytes were sent once"
    assert all(s_.state == "published" for s_ in box.all_sets())
    box.close()
    results = list(store.list_keys("results/extraction/"))
    assert len(results) == len(written)


def _wait_done(env: dict[str, str], n: int, *procs: Process) -> None:
    jobs = JobStore(settings_for(env).database.url)
    logs = "\n".join(p.output()[-2000:] for p in procs)
    wait_for(lambda: jobs.counts(campaign="c1").get("done", 0) == n, timeout=90, what=f"{n} sets done\n{logs}")


@contextmanager
def _frames_arrive_while_down(server: VersityGW | RedisServer, tmp_path: Path, env: dict[str, str],
                              frame_factory: FrameFactory, *, prefix: str, seed: int) -> Iterator[tuple[Process, Outbox]]:
    """The agent and a ready worker; ``server`` stopped and three frame sets written into the agent's folder.

    The block checks the agent's outbox during the outage; after it the server comes back, and every
    set must then be extracted with each frame stored exactly once.
    """
    incoming, cal, w = _setup(tmp_path, env, frame_factory)
    agent = _agent(tmp_path, env, incoming, cal)
    try:
        wait_for(lambda: worker_ready(w), timeout=60, what="worker ready")
        server.stop()
        written = [frame_factory.write_set(incoming, f"{prefix}{i}", seed=seed + i) for i in range(3)]
        box = _outbox(env)
        yield agent, box
        box.close()
        server.start()
        _wait_done(env, 3, agent, w)
        _check_exactly_once(env, written)
    finally:
        agent.stop()
        w.stop()


def test_s3_down_while_frames_arrive(tmp_path: Path, distributed_env: dict[str, str], s3_server: VersityGW,
                                     frame_factory: FrameFactory) -> None:
    with _frames_arrive_while_down(s3_server, tmp_path, distributed_env, frame_factory, prefix="s", seed=40) as (
        agent, box
    ):
        wait_for(lambda: len(box.all_frames()) == 6 and any(f.attempts > 0 for f in box.all_frames()), timeout=30,
                 what=f"uploads to fail while the store is down\n{agent.output()[-2000:]}")
        assert all(f.state == "pending" for f in box.all_frames())


def test_broker_down_while_frames_arrive(tmp_path: Path, distributed_env: dict[str, str], redis_server: RedisServer,
                                         frame_factory: FrameFactory) -> None:
    with _frames_arrive_while_down(redis_server, tmp_path, distributed_env, frame_factory, prefix="b", seed=50) as (
        agent, box
    ):
        wait_for(lambda: any(s.attempts > 0 for s in box.all_sets()), timeout=30,
                 what=f"publishing to fail while the broker is down\n{agent.output()[-2000:]}")
        # the store is up: every frame is uploaded meanwhile (the agent may be between a scan and its upload)
        wait_for(lambda: len(box.all_frames()) == 6 and all(f.state == "stored" for f in box.all_frames()),
                 timeout=30, what=f"frames to be stored while the broker is down\n{agent.output()[-2000:]}")
        assert not any(s.state == "published" for s in box.all_sets())
