"""A campaign interrupted by a full disk, then run again: no frame is ever published under another medium.

Two media on one rig share the rig's outbox. The first run stops when the data disk (a real tmpfs)
fills right after m2's frames reached the outbox, before they were published; the disk is then grown
and the campaign run again with a real worker process. Every catalogue version's frames (the lineage's
sha256) must be its own medium's, every frame set done exactly once, the job table and the catalogue
agreeing on each set's medium.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from phasecat.schemas import Channel
from phasecat.schemas.campaign import CampaignManifest
from phasecat.services.agent import CaptureAgent
from phasecat.services.campaign import run_campaign
from phasecat.services.catalogue.repository import Catalogue
from phasecat.services.commands.lineage import lineage
from phasecat.services.embedded import embedded_settings, start_worker
from phasecat.services.jobs import JobStore
from tests.support.media_data import MEDIA, can_mount, fill, frames_of, small_disk, write_two_media

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(not can_mount(), reason="needs root to mount a small tmpfs")]


def test_a_run_resumed_after_a_full_disk_publishes_every_set_under_its_own_medium(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = tmp_path / "campaign"
    manifest = CampaignManifest.from_file(write_two_media(root))
    with small_disk(tmp_path / "disk", "64m") as disk:
        settings = embedded_settings(disk / "data", publish="published", render_previews=False)
        original = CaptureAgent.add_files
        fillers: list[Path] = []

        def add_then_fill(self: CaptureAgent, paths: Any) -> int:
            n = original(self, paths)
            if self.cfg.medium == "m2":  # m2's frames are in the outbox, not yet published: the disk fills
                fillers.append(fill(disk))
            return n

        monkeypatch.setattr(CaptureAgent, "add_files", add_then_fill)
        with pytest.raises(Exception, match="full") as stopped:
            run_campaign(manifest, settings, wait=False, timeout_s=60)
        assert fillers, f"the run stopped before m2's frames reached the outbox: {stopped.value}"
        monkeypatch.setattr(CaptureAgent, "add_files", original)
        for f in fillers:  # the disk is grown
            f.unlink()

        worker = start_worker(settings, queues="extract,photon", concurrency=1)
        try:
            run = run_campaign(manifest, settings, wait=True, timeout_s=300, check=worker.check)
        finally:
            worker.stop()
        ids = run.frame_set_ids
        assert len(ids) == len(set(ids)) == 2 and set(run.states.values()) == {"done"}, run.as_dict()
        assert [c.medium for c in run.captures] == list(MEDIA)

        jobs = JobStore(settings.database.url)
        sets = jobs.list_sets(campaign=manifest.campaign)
        assert sorted(s.frame_set_id for s in sets) == sorted(ids), [s.frame_set_id for s in sets]
        own = {slug: frames_of(root, slug) for slug in MEDIA}
        catalogue = Catalogue.from_url(settings.database.url)
        published: dict[str, list[set[str]]] = {}
        for slug in MEDIA:
            for v in catalogue.list_versions(slug, Channel.G).items:
                lin = lineage(settings.database.url, slug, "G", str(v.version))
                shas = {f["sha256"] for f in lin["frames"]}
                assert shas and shas <= own[slug], (
                    f"{slug} v{v.version} holds frames of another medium: "
                    f"{ {m: len(shas & s) for m, s in own.items()} }")
                published.setdefault(slug, []).append(shas)
        # each medium published once, from its own frames; the job table says the same medium
        assert {slug: len(v) for slug, v in published.items()} == {slug: 1 for slug in MEDIA}, published
        for s in sets:
            assert s.medium in MEDIA and s.state == "done"
        for c in run.captures:
            medium_of = {s.frame_set_id: s.medium for s in sets}
            assert [medium_of[i] for i in c.frame_set_ids] == [c.medium], (c, medium_of)


def _record(medium: str) -> Any:
    from phasecat.schemas import ExtractionOptions, RigCalibration
    from phasecat.services.agent.capture import CaptureRecord

    cal = RigCalibration(rig_id="rig-c", depth_mm=20.0, pixel_pitch_mm=0.2)
    return CaptureRecord(campaign="c", rig_id="rig-c", medium=medium, calibration=cal, coefficients=None,
                         options=ExtractionOptions(), conditions=None, publish=True)


def test_an_outbox_row_keeps_its_capture_and_never_joins_another_mediums(tmp_path: Path) -> None:
    from phasecat.services.agent.outbox import Outbox, OutboxConflict

    box = Outbox(tmp_path / "outbox.sqlite")
    k1, k2 = box.register_capture(_record("m1")), box.register_capture(_record("m2"))
    assert k1 != k2 and box.register_capture(_record("m1")) == k1, "immutable, keyed by its content"
    kw: dict[str, Any] = dict(size=10, mtime_ns=5, role="signal", exposure_time_s=0.01, expected=2)
    assert box.add_frame(path="/r/m1_e0.dng", sha256="a" * 64, set_key="r/m1", capture_key=k1, **kw)
    with pytest.raises(OutboxConflict, match="already taken for medium 'm1'.*never published as medium 'm2'"):
        box.add_frame(path="/r/m1_e0.dng", sha256="a" * 64, set_key="r/m1", capture_key=k2, **kw)
    with pytest.raises(OutboxConflict, match="frame set 'r/m1' already belongs to the capture of medium 'm1'"):
        box.add_frame(path="/r/other.dng", sha256="b" * 64, set_key="r/m1", capture_key=k2, **kw)
    box.close()
    box = Outbox(tmp_path / "outbox.sqlite")  # reopened: the rows and the records are still there
    (s,) = box.all_sets()
    assert s.capture_key == k1 and box.capture(k1).medium == "m1"
    assert [f.capture_key for f in box.frames_of("r/m1")] == [k1]


def test_an_outbox_from_before_capture_records_drops_only_its_unpublished_rows(tmp_path: Path) -> None:
    import sqlite3

    from phasecat.services.agent.outbox import SCHEMA, Outbox

    path = tmp_path / "outbox.sqlite"
    old = SCHEMA.replace("    capture_key TEXT,\n", "").replace(",\n    capture_key TEXT\n", "\n")
    old = old.split("CREATE TABLE IF NOT EXISTS captures")[0]
    db = sqlite3.connect(path)
    db.executescript(old)
    for i, state in enumerate(("published", "closed")):
        db.execute("INSERT INTO sets (set_key, state, created_at, last_frame_at) VALUES (?, ?, 0, 0)", (f"s{i}", state))
    # f0 stored in the published set, f1 in the closed one, f2 a late frame of the published set not yet stored
    for i, (key, state) in enumerate((("s0", "stored"), ("s1", "stored"), ("s0", "pending"))):
        db.execute("INSERT INTO frames (path, filename, sha256, size_bytes, mtime_ns, set_key, captured_at, state) "
                   "VALUES (?, ?, ?, 1, 1, ?, 0, ?)", (f"/r/f{i}.dng", f"f{i}.dng", str(i) * 64, key, state))
    db.commit()
    db.close()
    box = Outbox(path)
    assert [s.set_key for s in box.all_sets()] == ["s0"], "the unpublished set of unknown capture is dropped"
    assert [f.filename for f in box.all_frames()] == ["f0.dng"], "…and every frame not stored and published"
    assert box.known("/r/f0.dng", 1, 1) and not box.known("/r/f1.dng", 1, 1), "…taken again when seen"
