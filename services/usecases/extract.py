"""Extraction: one frame set, given by its :class:`ExtractionRequest`, into a stored and published result.

:func:`run_extraction` fetches the request's frames from the object store (SHA-256 verified), runs
:func:`phasecat.pipelines.extract.extract_frame_set`, completes the provenance (every frame's hash, the
rig, the campaign, the calibration's hash), stores the :class:`ExtractionResult` create-only under
``results/extraction/<ExtractionRequest.result_key(ALGORITHM_VERSION)>.json``, archives the request next to
it, publishes the result to the catalogue and asks for a preview render.  A repeated request finds the
stored result and only finishes the bookkeeping (publish, preview, state ``done``).

The catalogue and the render queue come in as callables (:class:`Publisher`, :data:`RenderEnqueuer`), so
the use case knows neither the catalogue's storage nor Celery.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

from phasecat import schemas
from phasecat.pipelines.extract import ALGORITHM_VERSION, extract_frame_set
from phasecat.schemas import ExtractionRequest, ExtractionResult, RenderRequest
from phasecat.schemas.catalogue import PublishedVersion

from ..catalogue.publish import publish_extraction_result
from ..config import PhasecatSettings
from ..jobs import JobStore, State
from ..keys import render_task_id, request_object_key, result_object_key
from ..provenance import complete_provenance
from ..stores import NotFound, ObjectStore
from .errors import PermanentError
from .results import reuse_or_compute

#: sends a RenderRequest to the render queue under a task id (the worker's sends ``phasecat.render``)
RenderEnqueuer = Callable[[RenderRequest, str], None]

#: observers and fault-injection tests: called with the request after a set enters ``extracting``
extraction_started_hooks: list[Callable[[ExtractionRequest], None]] = []


class Publisher(Protocol):
    """Publishes an extraction's channels as catalogue versions (idempotent) and returns them."""

    def __call__(self, result: ExtractionResult, *, status: str,
                 parent_versions: dict[schemas.Channel, int] | None) -> list[PublishedVersion]: ...


def database_publisher(database_url: str) -> Publisher:
    """The in-process :class:`Publisher` onto the catalogue database at ``database_url``."""

    def publish(result: ExtractionResult, *, status: str,
                parent_versions: dict[schemas.Channel, int] | None) -> list[PublishedVersion]:
        return publish_extraction_result(result, database_url=database_url, status=status,
                                         parent_versions=parent_versions)

    return publish


@dataclass(frozen=True)
class ExtractionOutcome:
    """Where an extraction's result is, whether this run created it, and what the catalogue said."""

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


def _publish(result: ExtractionResult, settings: PhasecatSettings, publisher: Publisher,
             parent_versions: dict[schemas.Channel, int] | None = None,
             status: str | None = None) -> tuple[str | None, dict[schemas.Channel, int]]:
    """Hand the result to the catalogue (``worker.publish``, or the request's own ``status`` unless publishing
    is off); returns a short description and the versions."""
    if settings.worker.publish == "off":
        return None, {}
    mode: str = status or settings.worker.publish
    out = publisher(result, status=mode, parent_versions=parent_versions)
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
    publisher: Publisher | None = None,
    worker: str | None = None,
    enqueue_render: RenderEnqueuer | None = None,
) -> ExtractionOutcome:
    """Extract one frame set into a stored :class:`ExtractionResult` (idempotent).

    ``publisher`` is the catalogue (:func:`database_publisher` of ``settings.database.url`` when None);
    ``worker`` names who works on the set in the job tables.  ``enqueue_render(request, task_id)`` is
    called once the result is published, when previews are on (the render task's own result key makes a
    repeated render nothing).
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
        publish = publisher or database_publisher(settings.database.url)
        published, versions = _publish(result, settings, publish, req.parent_versions, req.publish_status)
        if enqueue_render is not None and result.result_key is not None:
            render = preview_request(result, versions, settings, req.coefficients)
            if render is not None:
                enqueue_render(render, render_task_id(result.result_key))
    jobs.advance(req.frame_set_id, State.DONE, result_key=key, result_object_key=obj, published=published)
    return ExtractionOutcome(req.frame_set_id, key, obj, created=created, published=published)
