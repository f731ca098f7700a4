"""A frame is complete by its own structure, not by a pause: written in thirds with pauses longer than the
settle time, it is taken only once whole; a file that changes after it was taken replaces its earlier
content in its set (one outbox row per file) and the set is extracted again."""

from __future__ import annotations

import hashlib
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from phasecat.pipelines.rawio import write_dng
from phasecat.services.agent.outbox import Outbox
from phasecat.services.agent.structure import structure_problem
from phasecat.services.agent.watcher import CompletenessTracker, list_candidates
from phasecat.services.config import PhasecatSettings
from phasecat.services.jobs import JobStore
from phasecat.services.stores import LocalStore
from phasecat.testing.frames import FrameFactory
from phasecat.testing.servers import settings_for, wait_for, worker_ready
from tests.integration.services.test_pipeline_outages import _agent, _outbox, _setup

T0 = 1_000_000_000_000  # ns: files get old mtimes, the tracker's clock is explicit


def _dng_bytes(tmp_path: Path, seed: int = 0, name: str = "whole.dng") -> bytes:
    cfa = np.random.default_rng(seed).integers(600, 4000, size=(64, 96), dtype=np.uint16)
    return write_dng(tmp_path / name, cfa, exposure_time_s=0.01).read_bytes()


def _write(path: Path, data: bytes, mtime_s: float) -> None:
    path.write_bytes(data)
    os.utime(path, ns=(int(mtime_s * 1e9), int(mtime_s * 1e9)))


def _thirds(data: bytes) -> list[bytes]:
    n = len(data)
    return [data[: n // 3], data[: 2 * n // 3], data]


def test_a_dng_written_in_thirds_is_complete_only_when_the_last_third_lands(tmp_path: Path) -> None:
    data = _dng_bytes(tmp_path)
    incoming = tmp_path / "in"
    incoming.mkdir()
    frame = incoming / "set_e0.dng"
    tracker = CompletenessTracker(settle_s=1.0, incomplete_after_s=1e6)
    t = T0 / 1e9
    for i, part in enumerate(_thirds(data)):
        t += 10.0  # a pause far longer than the settle time after every third
        _write(frame, part, t)
        done = [tracker.complete(list_candidates(incoming), now=t + dt) for dt in (2.0, 5.0)][-1]
        if i < 2:
            assert done == [], f"{len(part)} of {len(data)} bytes taken as complete"
            assert structure_problem(frame) is not None
        else:
            assert [Path(f.path).name for f in done] == ["set_e0.dng"]
            assert structure_problem(frame) is None


def test_tiff_subifds_and_strips_must_lie_within_the_file(tmp_path: Path) -> None:
    """DNG keeps its raw image in a SubIFD: a file cut inside that image's strips is not whole."""
    import tifffile

    path = tmp_path / "sub.dng"
    with tifffile.TiffWriter(path) as w:
        w.write(np.zeros((16, 16), np.uint16), subifds=1)  # a preview, with one SubIFD …
        w.write(np.ones((120, 160), np.uint16))  # … holding the full image
    data = path.read_bytes()
    assert structure_problem(path) is None
    with tifffile.TiffFile(path) as tif:
        sub = tif.pages[0].pages
        assert sub is not None
        end_of_sub = int(sub[0].dataoffsets[-1] + sub[0].databytecounts[-1])
    path.write_bytes(data[: end_of_sub - 1])
    problem = structure_problem(path)
    assert problem is not None and "beyond the file" in problem, problem
    path.write_bytes(data[:12])  # inside the first IFD
    assert structure_problem(path) is not None


def test_a_frame_never_whole_is_taken_after_incomplete_after_s_or_by_a_drain(tmp_path: Path) -> None:
    incoming = tmp_path / "in"
    incoming.mkdir()
    _write(incoming / "x_e0.cr3", b"not a raw file" * 64, T0 / 1e9)  # not TIFF: LibRaw decides
    problem = structure_problem(incoming / "x_e0.cr3")
    assert problem is not None and "LibRaw" in problem
    tracker = CompletenessTracker(settle_s=1.0, incomplete_after_s=30.0)
    now = T0 / 1e9 + 5
    assert tracker.complete(list_candidates(incoming), now=now) == []
    assert tracker.complete(list_candidates(incoming), now=now + 29) == []
    assert len(tracker.complete(list_candidates(incoming), now=now + 31)) == 1, "taken: its set fails with why"
    assert len(CompletenessTracker(settle_s=1.0).complete(list_candidates(incoming), now=now, final=True)) == 1


def test_a_file_changed_after_it_was_taken_replaces_it_in_its_set(tmp_path: Path) -> None:
    """The partial frame was taken (``incomplete_after_s`` 0: as a timing-only rule would); when the rest
    lands, its one outbox row takes the complete content and the set is published and extracted again."""
    from phasecat.schemas import RigCalibration
    from phasecat.services.agent import AgentConfig, CaptureAgent
    from phasecat.services.worker.app import client_app, queue_lengths

    s = PhasecatSettings(data_dir=tmp_path / "data")
    incoming = tmp_path / "in"
    incoming.mkdir()
    whole = _dng_bytes(tmp_path, seed=1)
    _write(incoming / "s1_e0.dng", whole[: len(whole) // 3], T0 / 1e9)
    cfg = AgentConfig(rig_id="r", campaign="c", medium="m", watch_dir=incoming, settle_s=1.0, group_timeout_s=5.0,
                      incomplete_after_s=0.0, calibration=RigCalibration(rig_id="r", depth_mm=20, pixel_pitch_mm=0.1))
    store = LocalStore(tmp_path / "objects")
    box = Outbox(tmp_path / "outbox.sqlite")
    jobs = JobStore(s.database.url)
    clock = [T0 / 1e9 + 100.0]
    agent = CaptureAgent(cfg, outbox=box, store=store, celery_app=client_app(s), jobs=jobs, clock=lambda: clock[0])
    assert agent.step()["added"] == 1
    clock[0] += 10.0
    assert agent.step()["published"] == 1
    (first,) = jobs.list_sets(campaign="c")
    _write(incoming / "s1_e0.dng", whole, clock[0] - 5.0)  # the rest of the frame lands
    assert agent.step()["added"] == 0, "changed since the last scan: not settled yet"
    clock[0] += 2.0
    assert agent.step()["added"] == 1
    rows = box.all_frames()
    assert len(rows) == 1, "one outbox row per file"
    assert rows[0].sha256 == hashlib.sha256(whole).hexdigest() and rows[0].size_bytes == len(whole)
    assert rows[0].state == "stored" and rows[0].uploads == 1
    clock[0] += 10.0
    assert agent.step()["published"] == 1, "the set is published again with the complete frame"
    (again,) = box.all_sets()
    assert again.state == "published" and again.frame_set_id != first.frame_set_id
    assert queue_lengths(client_app(s), ("extract",))["extract"] == 2 * 2, "two extractions requested"
    sets = {x.frame_set_id: x for x in jobs.list_sets(campaign="c")}
    assert set(sets) == {first.frame_set_id, again.frame_set_id}
    assert "superseded" in (sets[first.frame_set_id].reason or "")


@pytest.mark.integration
def test_agent_waits_for_a_frame_written_in_thirds_with_long_pauses(
        tmp_path: Path, distributed_env: dict[str, str], frame_factory: FrameFactory) -> None:
    """The real agent (``--settle-s 0.3``) and worker; a frame arrives in thirds 1.5 s apart."""
    staged = frame_factory.write_set(tmp_path / "staged", "slow", seed=71)
    incoming, cal, w = _setup(tmp_path, distributed_env, frame_factory)
    agent = _agent(tmp_path, distributed_env, incoming, cal)
    try:
        wait_for(lambda: worker_ready(w), timeout=60, what="worker ready")
        shutil.copy(staged.manifest, incoming / staged.manifest.name)
        first, slow = staged.frames
        shutil.copy(first, incoming / first.name)
        data = slow.read_bytes()
        target = incoming / slow.name
        for part in _thirds(data):
            with open(target, "wb") as fh:  # written in place, as a tethering tool without renames does
                fh.write(part)
            time.sleep(1.5)  # five times the settle time
        jobs = JobStore(settings_for(distributed_env).database.url)
        done = wait_for(lambda: next((x for x in jobs.list_sets(campaign="c1") if x.state in ("done", "failed")), None),
                        timeout=90, what=f"the set to finish\n{agent.output()[-2000:]}\n{w.output()[-2000:]}")
        assert done.state == "done", done.reason
        assert len(jobs.list_sets(campaign="c1")) == 1, "no set from a partial frame"
        box = _outbox(distributed_env)
        rows = box.all_frames()
        box.close()
        assert len(rows) == 2, [(r.filename, r.size_bytes) for r in rows]
        by_name = {r.filename: r for r in rows}
        assert by_name[slow.name].sha256 == hashlib.sha256(data).hexdigest()
        assert by_name[slow.name].size_bytes == len(data) and by_name[slow.name].uploads == 1
        assert sorted(r.sha256 for r in rows) == sorted(
            sha for sha, _ in jobs.frames_of(done.frame_set_id)), "extracted from the complete frames"
    finally:
        agent.stop()
        w.stop()
