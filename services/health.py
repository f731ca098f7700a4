"""Reachability of what the services depend on, as ``phasecat_dependency_up{dependency}`` (1 or 0).

Probed at scrape time by the ``/metrics`` endpoints (one cheap request each: a bucket check or a
directory test for the store, ``SELECT 1`` for the database, a connection for the broker), so the alert
rules in ``deploy/prometheus-alerts.yml`` see an unreachable store or database within one scrape.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from celery import Celery
from sqlalchemy import text

from .config import PhasecatSettings
from .metrics import CallbackCollector
from .sql import get_engine
from .stores import open_store

log = logging.getLogger(__name__)


def _up(what: str, probe: Callable[[], object]) -> float:
    try:
        probe()
    except Exception as exc:  # any failure means "not reachable now"; the reason goes to the log
        log.warning("%s unreachable: %s: %s", what, type(exc).__name__, exc)
        return 0.0
    return 1.0


def _select_one(url: str) -> None:
    with get_engine(url).connect() as conn:
        conn.execute(text("SELECT 1"))


def dependency_collector(settings: PhasecatSettings, app: Celery | None = None) -> CallbackCollector:
    """``phasecat_dependency_up{dependency=store|database|broker}``, probed at each scrape."""
    store = open_store(settings)

    def probe() -> dict[str, float]:
        out = {"store": _up("object store", store.ping), "database": _up("database", lambda: _select_one(
            settings.database.url))}
        if app is not None:
            out["broker"] = _up("broker", lambda: app.connection_for_read().ensure_connection(max_retries=1))
        return out

    return CallbackCollector("phasecat_dependency_up", "1 when the service can reach the dependency, else 0",
                             "dependency", probe)
