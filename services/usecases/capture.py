"""Captured frames into the job tables: :func:`record_captured` (FrameCaptured messages, one transaction per
frame set; a set becomes ``uploaded`` once all its frames are in)."""

from __future__ import annotations

from phasecat.schemas import FrameCaptured

from ..jobs import JobStore


def record_captured(jobs: JobStore, messages: list[FrameCaptured]) -> None:
    """FrameCaptured messages into the job tables, one transaction per frame set."""
    by_set: dict[str, list[FrameCaptured]] = {}
    for m in messages:
        by_set.setdefault(m.frame_set_id, []).append(m)
    for fsid, group in by_set.items():
        first = group[0].frame
        jobs.record_captured(
            fsid, campaign=first.campaign, medium=first.medium, rig_id=first.rig_id,
            frames_expected=max(m.frames_in_set for m in group),
            frames=[(m.frame.sha256, m.frame.object_key, m.frame.filename, m.frame.size_bytes) for m in group],
        )
