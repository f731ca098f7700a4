"""``phasecat doctor`` on the settings' own stores: the handles of :func:`~.usecases.reconcile.reconcile`.

The job tables and the catalogue of ``settings.database.url``, the store of ``settings.store`` and, with
``repair``, a sender through the settings' broker (the tasks it requeues go to the workers like any other).
:class:`DoctorTimer` runs it in a worker process every ``PHASECAT_DOCTOR_INTERVAL_S`` seconds.
"""

from __future__ import annotations

import logging
import threading

from .catalogue.factory import local_catalogue
from .config import PhasecatSettings
from .jobs import JobStore
from .requeue import task_sender
from .stores import open_store
from .usecases.reconcile import DoctorReport, Handles, reconcile

log = logging.getLogger(__name__)


def run_doctor(settings: PhasecatSettings, *, repair: bool = False) -> DoctorReport:
    """Reconcile (and with ``repair`` repair) the job tables, store and catalogue of ``settings``."""
    from .worker.app import client_app  # Celery: only to send what a repair requeues
    from .worker.names import EXTRACT, Queue

    catalogue = local_catalogue(settings.database.url)
    try:
        handles = Handles(store=open_store(settings), jobs=JobStore(settings.database.url), catalogue=catalogue,
                          send=task_sender(client_app(settings)) if repair else None,
                          extract_task=(EXTRACT, Queue.EXTRACT.value))
        return reconcile(settings, handles, repair=repair)
    finally:
        catalogue.close()


class DoctorTimer:
    """``doctor --repair`` every ``interval_s`` seconds on a daemon thread of one process (the worker's main
    process: Celery beat does not run in this deployment).  A failed round is logged and the next one comes
    on time; two workers with a timer each repair the same problem at most twice, and every repair is
    idempotent (a publish finds its version, a requeue moves a set only from ``failed``)."""

    def __init__(self, settings: PhasecatSettings, interval_s: float) -> None:
        self.settings, self.interval_s = settings, interval_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="phasecat-doctor", daemon=True)
        self.rounds = 0

    def start(self) -> DoctorTimer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def _loop(self) -> None:
        while not self._stop.wait(self.interval_s):
            try:
                report = run_doctor(self.settings, repair=True)
            except Exception:  # noqa: BLE001 - a store or database down: the next round tries again
                log.warning("doctor round failed", exc_info=True)
                continue
            self.rounds += 1
            for p in report.problems:
                log.warning("doctor: %s", p.line())


__all__ = ["DoctorTimer", "run_doctor"]
