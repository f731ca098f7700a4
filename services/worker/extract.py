"""The extraction tasks: thin adapters onto :mod:`..usecases.extract` and :mod:`..usecases.capture`.

``phasecat.extract`` takes an :class:`ExtractionRequest` and runs
:func:`~..usecases.extract.run_extraction` with the worker process's store, job tables and catalogue;
the preview it asks for goes to the render queue (:func:`render_enqueuer`).
``phasecat.frame_captured`` / ``phasecat.frames_captured`` record FrameCaptured messages in the job tables.
"""

from __future__ import annotations

import logging
import os
import socket
from typing import Any

from celery import Celery

from phasecat.schemas import ExtractionRequest, FrameCaptured, RenderRequest

from ..usecases.capture import record_captured
from ..usecases.errors import PermanentError
from ..usecases.extract import RenderEnqueuer, database_publisher, run_extraction
from .base import PipelineTask
from .names import EXTRACT, FRAME_CAPTURED, FRAMES_CAPTURED, RENDER, Queue

logger = logging.getLogger("phasecat.services.worker")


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


def extract(task: PipelineTask, request: dict[str, Any]) -> dict[str, Any]:
    """ExtractionRequest → stored ExtractionResult; returns where it is (``ExtractionOutcome``)."""
    req = ExtractionRequest.model_validate(request)
    outcome = run_extraction(
        req, store=task.store, jobs=task.jobs, settings=task.settings,
        publisher=database_publisher(task.settings.database.url),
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
