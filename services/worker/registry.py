"""A worker's Celery app: the sender's app (:mod:`.app`) with every task registered, and the hooks
of its pool processes.

Registration happens here and only here: each task module (:mod:`.extract`, :mod:`.simulate`,
:mod:`.render`, and any ``worker.extra_task_modules``) exposes ``register(app)``, and
:func:`create_app` calls them.  The task modules import :mod:`.names` and :mod:`.base`, never this
module or :mod:`.app`, so nothing imports back.  Only ``phasecat worker`` imports this module: it
loads the science (the task modules), which a sender never needs.

Nothing that forks badly (rawpy, PyOpenCL, Mitsuba) is initialised at import; each worker process does
it in ``worker_process_init`` (:func:`install_process_hooks`).
"""

from __future__ import annotations

import importlib
import logging
import os
from types import ModuleType
from typing import Any

from celery import Celery, signals

from ..config import PhasecatSettings
from ..metrics import mark_process_dead
from ..sql import dispose_after_fork
from . import extract, render, simulate
from .app import client_app
from .names import Queue

log = logging.getLogger(__name__)

#: the modules whose ``register(app)`` adds the built-in tasks
TASK_MODULES: tuple[ModuleType, ...] = (extract, simulate, render)


def create_app(settings: PhasecatSettings) -> Celery:
    """A worker's app: :func:`~.app.client_app` with every task registered (built-in and
    ``extra_task_modules``)."""
    app = client_app(settings)
    extra = [importlib.import_module(name) for name in settings.worker.extra_task_modules]
    for module in (*TASK_MODULES, *extra):
        module.register(app)
    return app


def _init_process(settings: PhasecatSettings) -> None:
    """Per-process initialisation, after the fork (rawpy#265, pyopencl#156)."""
    dispose_after_fork()  # never share a pooled DB connection with the parent
    import rawpy  # noqa: F401  (LibRaw initialised in this process, not inherited)

    if Queue.PHOTON in settings.worker.queues:
        try:
            # this process's own OpenCL context, created after the fork (the parent never makes one)
            from phasecat.pipelines.photon.opencl import get_runtime

            get_runtime()
        except Exception:  # the task reports a missing device itself, with its reason
            log.warning("photon engine initialisation failed", exc_info=True)
    if Queue.RENDER in settings.worker.queues:
        render.init_renderer()


def install_process_hooks(app: Celery) -> None:
    """Connect the pool-process start and shutdown hooks of a worker running ``app`` (``phasecat worker``)."""
    settings: PhasecatSettings = app.conf.phasecat_settings

    def init(**_: Any) -> None:
        _init_process(settings)

    def shutdown(pid: int | None = None, **_: Any) -> None:
        mark_process_dead(pid or os.getpid())

    signals.worker_process_init.connect(init, weak=False)
    signals.worker_process_shutdown.connect(shutdown, weak=False)
