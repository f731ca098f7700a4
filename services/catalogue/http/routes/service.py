"""``/healthz``, ``/metrics`` and the API docs (Swagger UI 5 served from this app, no CDN: :mod:`..apidocs`)."""

from __future__ import annotations

import logging

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from sqlalchemy import text
from starlette.responses import Response

from phasecat.schemas import SCHEMA_VERSION

from ..apidocs import docs_page
from ..deps import CatalogueDep, Read
from ..middleware import Metrics
from ..representations import json_response

log = logging.getLogger(__name__)

router = APIRouter()


@router.get("/healthz", tags=["service"], responses={503: {"description": "database unreachable"}})
def healthz(catalogue: CatalogueDep) -> Response:
    try:
        with catalogue.engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    except Exception as exc:  # noqa: BLE001 — any database failure means unhealthy
        log.warning("health check failed: %s", type(exc).__name__)
        return json_response({"status": "unavailable", "database": "unreachable"}, status_code=503)
    return json_response({"status": "ok", "database": "ok", "schema_version": SCHEMA_VERSION})


@router.get(
    "/metrics", tags=["service"], response_class=Response, responses={200: {"content": {"text/plain": {}}}}
)
def metrics_endpoint(request: Request, catalogue: CatalogueDep) -> Response:
    metrics: Metrics = request.app.state.metrics
    try:
        stats = catalogue.stats()
        metrics.media.set(stats["media"])
        metrics.versions.set(stats["versions"])
    except Exception:  # noqa: BLE001 — metrics must answer even when the database does not
        log.warning("catalogue statistics unavailable for /metrics")
    return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)


@router.get("/docs", include_in_schema=False, dependencies=[Read])  # reads need a token → so does /docs
def docs() -> HTMLResponse:
    return docs_page()
