"""The ``phasecat.render`` task (queue ``render``): a thin adapter onto :func:`..usecases.render.run_render`.

It takes a :class:`schemas.RenderRequest`, gives the renderer a share of the task's soft time limit and
returns the :class:`schemas.RenderResult`.  Mitsuba is initialised in each render worker process after
the fork (:func:`init_renderer`), or on first use — never at import, never in the parent.
"""

from __future__ import annotations

import logging
import os
from typing import Any

from celery import Celery

from phasecat.schemas import RenderRequest

from ..catalogue.repository import Catalogue
from ..usecases.render import run_render
from .base import PipelineTask
from .names import RENDER

log = logging.getLogger("phasecat.services.worker")


class _Catalogues:
    pid = -1
    catalogue: Catalogue | None = None


_catalogues = _Catalogues()


def process_catalogue(database_url: str) -> Catalogue:
    """The catalogue handle of this worker process (rebuilt after a fork)."""
    if _catalogues.catalogue is None or _catalogues.pid != os.getpid():
        _catalogues.catalogue, _catalogues.pid = Catalogue.from_url(database_url), os.getpid()
    return _catalogues.catalogue


def render_preview(task: PipelineTask, request: dict[str, Any]) -> dict[str, Any]:
    """RenderRequest → RenderResult (as a JSON dict): preview PNG stored and attached to the catalogue."""
    req = RenderRequest.model_validate(request)
    # leave a fifth of the soft limit for storing, attaching and one pass that started just in time
    budget = 0.8 * float(task.settings.worker.task_soft_time_limit_s)
    if task.settings.render.time_budget_s is not None:
        budget = min(budget, float(task.settings.render.time_budget_s))
    catalogue = process_catalogue(task.settings.database.url)
    result = run_render(req, store=task.store, catalogue=catalogue, time_budget_s=budget)
    log.info("preview of %s: %s (%d spp, rel_noise %s)", req.medium, result.image_key, result.samples, result.rel_noise)
    return result.model_dump(mode="json")


def init_renderer() -> None:
    """Select Mitsuba's variant in a render worker process, after the fork."""
    from phasecat.pipelines.render import _mi

    try:
        _mi()
    except Exception:  # the task reports the problem itself, with its reason
        log.warning("Mitsuba initialisation failed", exc_info=True)


def register(app: Celery) -> None:
    """Add the render task to ``app``."""
    app.task(bind=True, base=PipelineTask, name=RENDER)(render_preview)
