"""The worker a command starts for itself in embedded mode (no separate ``phasecat worker`` running)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ..config import PhasecatSettings


@contextmanager
def embedded_worker(settings: PhasecatSettings, *, wanted: bool, concurrency: int) -> Iterator[Any]:
    """A worker child process for the block, or None.

    Started only when ``wanted`` (the command waits for results and was not told that a worker is
    already running) and ``settings.embedded``; it consumes the render queue too when previews are
    on, and is stopped when the block ends, however it ends.  The caller passes its ``check`` on to
    the wait loop, which then fails at once if the worker died.
    """
    if not (wanted and settings.embedded):
        yield None
        return
    # lazy: the embedded runner imports Celery, which only the waiting commands need
    from ..embedded import start_worker

    worker = start_worker(settings, queues="extract,photon,render" if settings.render.previews else
                          "extract,photon", concurrency=concurrency)
    try:
        yield worker
    finally:
        worker.stop()
