"""Extraction: the use case :func:`run_extraction` (no Celery) and its thin tasks.

``phasecat.extract`` takes an :class:`ExtractionRequest`, fetches its frames (SHA-256 verified), runs
:func:`phasecat.pipelines.extract.extract_frame_set`, completes the provenance (every frame's hash, the
rig, the campaign, the calibration's hash), stores the :class:`ExtractionResult` create-only under
``results/extraction/<ExtractionRequest.result_key(ALGORITHM_VERSION)>.json``, publishes it to the
catalogue (``worker.publish``) and asks for a preview render.  A redelivered or repeated task finds the
stored result and only finishes the bookkeeping (publish, preview, state ``done``).

``phasecat.frame_captured`` / ``phasecat.frames_captured`` record FrameCaptured messages in the job tables.
"""

from __future__ import annotations

import logging
import os
import socket
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from celery import Celery

from phasecat import schemas
from phasecat.pipelines.extract import ALGORITHM_VERSION, extract_frame_set
from phasecat.schemas import ExtractionRequest, ExtractionResult, FrameCaptured, RenderRequest

from ..catalogue.publish import publish_extraction_result
from ..config import PhasecatSettings
from ..jobs import JobStore, State
from ..keys import render_task_id, request_object_key, result_object_key
from ..provenance import complete_provenance
from ..stores import NotFound, ObjectStore
from .base import PermanentError, PipelineTask, reuse_or_compute
from .names import EXTRACT, FRAME_CAPTURED, FRAMES_CAPTURED, RENDER, Queue

logger = logging.getLogger("phasecat.services.worker")

#: sends a RenderRequest to the render queue under a task id; the extract task's is :func:`render_enqueuer`
RenderEnqueuer = Callable[[RenderRequest, str], None]

#: observers and fault-injection tests: called with the request after a set enters ``extracting``
extraction_started_hooks: list[Callable[[ExtractionRequest], None]] = []


@dataclass(frozen=True)
class ExtractionOutcome:
    frame_set_id: str
    result_key: str
    object_key: str
    created: bool
    published: str | None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _materialise(store: ObjectStore, refs: list[schemas.FrameRef], directory: Path) -> list[Path]:
    """Fetch frames (SHA-256 verified) into ``directory`` under their original file names."""
    directory.mkdir(parents=True, exist_ok=True)
    out = []
    for i, ref in enumerate(refs):
        try:
            data = store.get_verified(ref.object_key, ref.sha256)
        except NotFound as exc:
            raise PermanentError(f"frame {ref.filename or ref.sha256} is missing from the store: {exc}") from exc
        name = Path(ref.filename or f"{ref.sha256}.dng").name
        path = directory / (name if not (directory / name).exists() else f"{i}-{name}")
        path.write_bytes(data)
        out.append(path)
    return out


def _publish(result: ExtractionResult, settings: PhasecatSettings,
             parent_versions: dict[schemas.Channel, int] | None = None,
             status: str | None = None) -> tuple[str | None, dict[schemas.Channel, int]]:
    """Hand the result to the catalogue (``worker.publish``, or the request's own ``status`` unless publishing
    is off); returns a short description and the versions."""
    if settings.worker.publish == "off":
        return None, {}
    mode: str = status or settings.worker.publish
    out = publish_extraction_result(result, database_url=settings.database.url, status=mode,
                                    parent_versions=parent_versions)
    versions = ", ".join(f"{v.channel.value} v{v.version}" for v in out)
    return f"{result.medium} {mode}: {versions}"[:200], {v.channel: v.version for v in out}


def preview_request(
    result: ExtractionResult, versions: dict[schemas.Channel, int], settings: PhasecatSettings,
    coefficients: dict[schemas.Channel, schemas.ChannelCoefficients] | None = None,
) -> RenderRequest | None:
    """The preview render of freshly published versions (``render`` section), or None when off."""
    r = settings.render
    if not r.previews or not versions or result.medium is None:
        return None
    return RenderRequest(
        medium=result.medium, versions=versions, coefficients=coefficients or None, scene=r.scene,
        width=r.width, height=r.height, samples=r.samples, max_depth=r.max_depth, density_scale=r.density_scale,
    )


def _compute(req: ExtractionRequest, key: str, store: ObjectStore) -> ExtractionResult:
    """Fetch the frames and extract; the result carries its key, the set and a complete provenance."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="phasecat-frames-") as tmp:
        # Frames go to the extractor as files under their original names, so its errors name them.
        paths = _materialise(store, req.frames, Path(tmp))
        extras: dict[str, Path | None] = {"dark": None, "flat": None, "reference": None}
        for name, ref in (("dark", req.dark_frame), ("flat", req.flat_frame), ("reference", req.reference_frame)):
            if ref is not None:
                extras[name] = _materialise(store, [ref], Path(tmp) / name)[0]
        t_fetch = time.perf_counter() - t0
        exposures = [f.exposure_time_s for f in req.frames]
        known = [e for e in exposures if e is not None]
        try:
            result = extract_frame_set(
                paths, calibration=req.calibration, options=req.options, coefficients=req.coefficients,
                dark=extras["dark"], flat=extras["flat"], reference=extras["reference"],
                exposure_times_s=known if len(known) == len(exposures) else None,
            )
        except ValueError as exc:
            # the temporary folder means nothing to the reader; the file name is what they look for
            detail = str(exc).replace(f"{tmp}{os.sep}", "")
            raise PermanentError(f"extraction of frame set {req.frame_set_id} failed: {detail}") from exc
    result = result.model_copy(update={
        "result_key": key, "frame_set_id": req.frame_set_id, "medium": req.medium,
        "calibration": result.calibration or req.calibration,
        "timings_s": {**result.timings_s, "fetch_frames": round(t_fetch, 6)},
    })
    refs = [f for f in (*req.frames, req.dark_frame, req.flat_frame, req.reference_frame) if f is not None]
    return complete_provenance(result, frame_sha256=[f.sha256 for f in req.frames], calibration=req.calibration,
                               campaign=req.campaign, frames=refs, conditions=req.conditions, reason=req.reason,
                               parent_versions=req.parent_versions, coefficients=req.coefficients)


def run_extraction(
    req: ExtractionRequest,
    *,
    store: ObjectStore,
    jobs: JobStore,
    settings: PhasecatSettings,
    worker: str | None = None,
    enqueue_render: RenderEnqueuer | None = None,
) -> ExtractionOutcome:
    """Extract one frame set into a stored :class:`ExtractionResult` (idempotent).

    ``enqueue_render(request, task_id)`` is called once the result is published, when previews are on
    (the render task's own result key makes a repeated render nothing).
    """
    key = req.result_key(ALGORITHM_VERSION)
    obj = result_object_key("extraction", key)
    set_fields: dict[str, Any] = dict(campaign=req.campaign, medium=req.medium, rig_id=req.calibration.rig_id,
                                      frames_expected=len(req.frames))

    def compute() -> ExtractionResult:
        jobs.begin_extraction(req.frame_set_id, **set_fields, worker=worker, worker_pid=os.getpid(), result_key=key)
        for hook in extraction_started_hooks:
            hook(req)
        return _compute(req, key, store)

    # The request is archived next to its result (create-only): ``phasecat reextract`` re-runs it.
    request_key = request_object_key(key)
    if not store.exists(request_key):
        store.put_json(request_key, req.model_copy(update={"publish": True}), metadata={"kind": "extraction_request"})
    result, created = reuse_or_compute(store, "extraction", key, ExtractionResult, compute,
                                       metadata={"algorithm-version": ALGORITHM_VERSION})
    if not created:  # a previous delivery (or an identical request) did the work: finish the bookkeeping
        jobs.ensure_set(req.frame_set_id, **set_fields)
    current = jobs.get(req.frame_set_id)
    published = current.published if current else None
    if req.publish:  # the catalogue's publish is idempotent: finish what a lost delivery may not have
        published, versions = _publish(result, settings, req.parent_versions, req.publish_status)
        if enqueue_render is not None and result.result_key is not None:
            render = preview_request(result, versions, settings, req.coefficients)
            if render is not None:
                enqueue_render(render, render_task_id(result.result_key))
    jobs.advance(req.frame_set_id, State.DONE, result_key=key, result_object_key=obj, published=published)
    return ExtractionOutcome(req.frame_set_id, key, obj, created=created, published=published)


def render_enqueuer(celery_app: Celery) -> RenderEnqueuer:
    """``enqueue_render`` of the extract task: ``phasecat.render`` on queue ``render`` under the given id."""

    def send(render: RenderRequest, task_id: str) -> None:
        # Once rendered, the result backend says so: a repeated extraction does not queue it again.
        # (Any other repeat is cheap: the render task finds its stored result and renders nothing.)
        if celery_app.AsyncResult(task_id).state == "SUCCESS":
            return
        celery_app.send_task(RENDER, args=[render.model_dump(mode="json")], queue=Queue.RENDER, task_id=task_id)
        logger.info("preview of %s v%s requested (%s)", render.medium,
                    ",".join(f"{c.value}{v}" for c, v in sorted((render.versions or {}).items())), task_id)

    return send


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


def extract(task: PipelineTask, request: dict[str, Any]) -> dict[str, Any]:
    """ExtractionRequest → stored ExtractionResult; returns where it is (``ExtractionOutcome``)."""
    req = ExtractionRequest.model_validate(request)
    outcome = run_extraction(
        req, store=task.store, jobs=task.jobs, settings=task.settings,
        worker=f"{socket.gethostname()}:{os.getpid()}", enqueue_render=render_enqueuer(task.app),
    )
    logger.info("result %s (%s)", outcome.object_key, "new" if outcome.created else "already stored")
    return outcome.as_dict()


def frame_captured(task: PipelineTask, message: dict[str, Any]) -> dict[str, Any]:
    """Record one FrameCaptured message in the job tables (state ``uploaded`` once all frames are in)."""
    msg = FrameCaptured.model_validate(message)
    record_captured(task.jobs, [msg])
    return {"frame_set_id": msg.frame_set_id, "frames": 1}


def frames_captured(task: PipelineTask, messages: list[dict[str, Any]]) -> dict[str, Any]:
    """Record the FrameCaptured messages of one frame set, sent together (one task per set)."""
    msgs = [FrameCaptured.model_validate(m) for m in messages]
    if not msgs:
        raise PermanentError(f"{FRAMES_CAPTURED} needs at least one FrameCaptured message")
    record_captured(task.jobs, msgs)
    return {"frame_set_id": msgs[0].frame_set_id, "frames": len(msgs)}


def register(app: Celery) -> None:
    """Add the extraction tasks to ``app``."""
    for name, fn in ((EXTRACT, extract), (FRAME_CAPTURED, frame_captured), (FRAMES_CAPTURED, frames_captured)):
        app.task(bind=True, base=PipelineTask, name=name)(fn)
