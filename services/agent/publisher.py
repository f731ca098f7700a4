"""Publish complete, stored frame sets: their ``FrameCaptured`` messages (one per frame), then the
``ExtractionRequest``.

Messages go through Celery's ``send_task`` by name, so the agent never imports
the workers' code. Publishing is at-least-once: a set re-published after a
crash is harmless because the worker's result key is idempotent.
"""

from __future__ import annotations

import hashlib
import logging
import math
from datetime import UTC, datetime

from celery import Celery

from phasecat import schemas
from phasecat.schemas import ExtractionOptions, ExtractionRequest, FrameCaptured, FrameRef, RigCalibration

from ..keys import frame_key
from ..worker.names import EXTRACT, FRAMES_CAPTURED, Queue
from .outbox import OutboxFrame, OutboxSet

log = logging.getLogger(__name__)


def frame_set_id(campaign: str, set_key: str, frames: list[OutboxFrame]) -> str:
    """Stable id of a set: campaign, group name and the hash of its frames' hashes."""
    h = hashlib.sha256("".join(sorted(f.sha256 for f in frames)).encode()).hexdigest()[:12]
    return f"{campaign}:{set_key}:{h}"


def build_messages(
    s: OutboxSet,
    frames: list[OutboxFrame],
    *,
    rig_id: str,
    campaign: str,
    medium: str,
    calibration: RigCalibration,
    coefficients: dict[schemas.Channel, schemas.ChannelCoefficients] | None,
    options: ExtractionOptions,
    publish: bool,
    agent_id: str | None,
    conditions: schemas.MeasurementConditions | None = None,
) -> tuple[list[FrameCaptured], ExtractionRequest]:
    assert s.frame_set_id is not None
    refs: dict[int, FrameRef] = {}
    for f in frames:
        refs[f.id] = FrameRef(
            sha256=f.sha256,
            object_key=f.object_key or frame_key(f.sha256),
            size_bytes=f.size_bytes,
            filename=f.filename,
            exposure_time_s=f.exposure_time_s,
            rig_id=rig_id,
            medium=medium,
            campaign=campaign,
            captured_at=datetime.fromtimestamp(f.captured_at, UTC),
            bracket_group=s.set_key,
            role=f.role,
        )
    captured = [
        FrameCaptured(
            frame=refs[f.id], frame_set_id=s.frame_set_id, frames_in_set=len(frames), calibration=calibration,
            coefficients=coefficients, agent_id=agent_id,
        )
        for f in frames
    ]
    by_role: dict[str, list[FrameRef]] = {}
    for f in frames:
        by_role.setdefault(f.role, []).append(refs[f.id])
    signal = sorted(by_role.get("signal", []), key=lambda r: (r.exposure_time_s or 0.0, r.filename or ""))
    if not signal:
        raise ValueError(f"frame set {s.set_key} has no signal frame (only {sorted(by_role)})")

    longest = max((r.exposure_time_s for r in signal if r.exposure_time_s is not None), default=None)

    def one(role: str) -> FrameRef | None:
        items = by_role.get(role, [])
        if len(items) <= 1:
            return items[0] if items else None
        chosen = pick_companion(items, longest)
        log.warning("set %s has %d %s frames; an extraction subtracts one from every exposure: %s (%s), the one "
                    "matching the bracket's longest exposure%s; not used: %s", s.set_key, len(items), role,
                    chosen.filename, _seconds(chosen.exposure_time_s),
                    "" if longest is None else f" ({_seconds(longest)})",
                    ", ".join(f"{r.filename} ({_seconds(r.exposure_time_s)})" for r in items if r is not chosen))
        return chosen

    request = ExtractionRequest(
        frame_set_id=s.frame_set_id,
        medium=medium,
        campaign=campaign,
        frames=signal,
        dark_frame=one("dark"),
        flat_frame=one("flat"),
        reference_frame=one("reference"),
        calibration=calibration,
        coefficients=coefficients,
        options=options,
        publish=publish,
        conditions=conditions,
    )
    return captured, request


def pick_companion(items: list[FrameRef], longest_s: float | None) -> FrameRef:
    """The dark (flat, reference) for a bracket whose longest exposure is ``longest_s``: the one of that
    exposure (within 1 %), else the nearest in log-exposure; without exposure times, the longest (then the
    last by name). The longest exposure carries the faint wings, where a dark matters most; the shorter ones
    only fill in where it saturates, where the signal dwarfs any dark."""
    def rank(r: FrameRef) -> tuple[float, float]:
        t = r.exposure_time_s
        if longest_s is None or t is None or t <= 0 or longest_s <= 0:
            return (math.inf if t is None else 0.0, -(t or 0.0))
        off = abs(math.log(t / longest_s))
        return (0.0 if off <= math.log(1.01) else off, -t)

    # min() keeps the first of equals: the last by name
    return min(sorted(items, key=lambda r: r.filename or "", reverse=True), key=rank)


def _seconds(t: float | None) -> str:
    return "exposure unknown" if t is None else f"{t:g} s"


def send(celery_app: Celery, captured: list[FrameCaptured], request: ExtractionRequest) -> None:
    """Publish the messages; raises kombu's OperationalError when the broker is unreachable."""
    policy = {"max_retries": 1, "interval_start": 0, "interval_step": 0.5, "interval_max": 1}
    # the set's FrameCaptured messages travel together: one small task per set instead of one per frame
    celery_app.send_task(FRAMES_CAPTURED, args=[[m.model_dump(mode="json") for m in captured]],
                         queue=Queue.EXTRACT, retry=True, retry_policy=policy)
    celery_app.send_task(EXTRACT, args=[request.model_dump(mode="json")], queue=Queue.EXTRACT,
                         retry=True, retry_policy=policy)
