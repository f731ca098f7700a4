"""Fault injection for the pipeline tests, loaded by test workers via PHASECAT_EXTRA_TASK_MODULES.

* ``phasecat.test.poison``: kills its own worker process on every delivery;
* an extraction hook that holds an extraction (already in state ``extracting``)
  for as long as the file named by ``PHASECAT_TEST_HOLD_FILE`` exists, so a
  test can SIGKILL the worker process mid-extraction without racing;
* an extraction hook that raises a :class:`TransientError` for as long as the file named by
  ``PHASECAT_TEST_TRANSIENT_FILE`` exists: a dependency that is down, in a mode without servers;
* an extraction hook that, for as long as the file named by ``PHASECAT_TEST_STALL_FILE`` exists, sleeps
  through the soft time limit too: a pool process stuck in a call that never returns (a write to a
  database behind a partition), which only the hard time limit ends.
"""

from __future__ import annotations

import os
import signal
import time
from typing import Any

from celery import Celery
from celery.exceptions import SoftTimeLimitExceeded

from phasecat.services.usecases import extract
from phasecat.services.usecases.errors import TransientError
from phasecat.services.worker.base import PipelineTask


def poison(self: PipelineTask, payload: dict[str, Any]) -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def _hold(_req: Any) -> None:
    marker = os.environ.get("PHASECAT_TEST_HOLD_FILE")
    deadline = time.monotonic() + 60
    while marker and os.path.exists(marker) and time.monotonic() < deadline:
        time.sleep(0.05)


def _transient(_req: Any) -> None:
    marker = os.environ.get("PHASECAT_TEST_TRANSIENT_FILE")
    if marker and os.path.exists(marker):
        raise TransientError(f"a dependency is down ({os.path.basename(marker)} exists)")


def _stall(_req: Any) -> None:
    marker = os.environ.get("PHASECAT_TEST_STALL_FILE")
    deadline = time.monotonic() + 120
    while marker and os.path.exists(marker) and time.monotonic() < deadline:
        try:
            time.sleep(0.05)
        except SoftTimeLimitExceeded:
            continue


def register(app: Celery) -> None:
    """Add the poison task and the hold hook (called by the app factory: PHASECAT_EXTRA_TASK_MODULES)."""
    app.task(bind=True, base=PipelineTask, name="phasecat.test.poison", queue="extract")(poison)
    for hook in (_hold, _transient, _stall):
        if hook not in extract.extraction_started_hooks:
            extract.extraction_started_hooks.append(hook)
