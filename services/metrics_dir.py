"""prometheus-client's multiprocess folder (``PROMETHEUS_MULTIPROC_DIR``), set up before any metric exists.

Celery's prefork pool runs tasks in child processes: each writes its metrics to files in this folder and
the parent serves the merged view (:func:`phasecat.services.metrics.serve`).  A metric created before the
folder is named keeps an in-process value that no other process sees, so the folder is prepared before
:mod:`.metrics` is imported; this module therefore imports neither prometheus-client nor :mod:`.metrics`.
"""

from __future__ import annotations

import logging
import os
import shutil
import socket
import sys
import tempfile
from pathlib import Path

log = logging.getLogger(__name__)

#: prometheus-client reads its mode from this process-environment variable, in this process and every child
MULTIPROC_DIR_VARIABLE = "PROMETHEUS_MULTIPROC_DIR"


def prepare_multiprocess_dir(base: str | os.PathLike[str] | None = None) -> Path:
    """A fresh, empty ``PROMETHEUS_MULTIPROC_DIR``: ``base/<host>-<pid>``, else a new temporary folder."""
    if "phasecat.services.metrics" in sys.modules:
        log.warning("phasecat.services.metrics was imported before the worker set up multiprocess mode")
    if base is not None:
        target = Path(base) / f"{socket.gethostname()}-{os.getpid()}"
    else:
        target = Path(tempfile.mkdtemp(prefix="phasecat-metrics-"))
    shutil.rmtree(target, ignore_errors=True)
    target.mkdir(parents=True)
    # the pool processes inherit the process environment, and with it the folder
    os.environ[MULTIPROC_DIR_VARIABLE] = str(target)
    return target


def multiprocess_enabled() -> bool:
    """prometheus-client's multiprocess mode is on (its variable is how it is configured: process env)."""
    return bool(os.environ.get(MULTIPROC_DIR_VARIABLE))
