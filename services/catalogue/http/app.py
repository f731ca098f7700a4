"""The catalogue's FastAPI app under ``/api/v1`` plus the HTML page.

Conventions of every endpoint:

* errors are ``application/problem+json`` (RFC 9457) with ``status``, ``title``, ``detail``;
* lists are paged with an opaque ``cursor`` (pass ``next_cursor`` back), ``limit`` ≤ 200;
* GET responses carry an ``ETag``; ``If-None-Match`` answers ``304``;
* moving an existing alias needs ``If-Match`` with the alias's ETag (``428`` without, ``412`` stale);
* writes need ``Authorization: Bearer <token>`` with the ``write`` scope, checked before the body is
  read; bodies above ``max_body_bytes`` answer ``413``; reads need a ``read`` token only when
  ``PHASECAT_CATALOGUE_READ_REQUIRES_TOKEN`` is true; tokens are never logged, echoed or accepted in URLs.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from starlette.concurrency import run_in_threadpool

from phasecat.schemas import SCHEMA_VERSION
from phasecat.schemas.catalogue import Problem
from phasecat.services.stores import ObjectStore

from ..environment import load_settings
from ..repository import Catalogue
from ..settings import CatalogueSettings
from .apidocs import DOCS_STATIC, DocsAssets
from .deps import Read
from .etags import BodyCache
from .fastpath import CachedVersions
from .middleware import Guard, Metrics
from .problems import install_handlers
from .routes import aliases, files, lineage, media, pages, phase_functions, service

#: the largest request body accepted (a 3-channel result of 65 536-point tables with σ is ≈ 10 MB)
MAX_BODY_BYTES = 16 * 1024 * 1024

DESCRIPTION = (
    "Versioned non-parametric scattering phase functions per medium and colour channel. "
    "Tables are in sr⁻¹ with ∫p dω = 1 (the paper's 4π convention is 4π·p); angles in radians."
)


def create_app(
    settings: CatalogueSettings | None = None,
    *,
    catalogue: Catalogue | None = None,
    store: ObjectStore | None = None,
    max_body_bytes: int = MAX_BODY_BYTES,
) -> FastAPI:
    """The catalogue app; ``catalogue`` overrides the one built from ``settings.database_url``,
    ``store`` the object store of the previews (opened from ``PHASECAT_STORE_URL`` on first use)."""
    settings = settings or load_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if app.state.catalogue is None:
            app.state.catalogue = await run_in_threadpool(
                Catalogue.from_url, settings.database_url, migrate=settings.catalogue_auto_migrate
            )
        yield

    app = FastAPI(
        title="Phasecat catalogue",
        version=SCHEMA_VERSION,
        description=DESCRIPTION,
        lifespan=lifespan,
        openapi_url=None,  # served by _serve_openapi, behind the read dependency (a token when reads need one)
        docs_url=None,  # served by routes.service from the vendored Swagger UI 5, not a CDN
        redoc_url=None,
    )
    app.state.catalogue = catalogue
    app.state.store = store
    app.state.settings = settings
    app.state.tokens = settings.tokens()
    app.state.metrics = Metrics()
    app.state.body_cache = BodyCache()
    install_handlers(app)
    for module in (service, media, phase_functions, lineage, aliases, files, pages):
        app.include_router(module.router)
    app.mount(DOCS_STATIC, DocsAssets(), name="docs-static")
    app.add_middleware(CachedVersions, state=app.state, routes=_fast_routes())
    app.add_middleware(
        Guard, metrics=app.state.metrics, tokens=app.state.tokens, max_body_bytes=max_body_bytes
    )
    _add_problem_schema(app, reads_open=not settings.catalogue_read_requires_token)
    _serve_openapi(app)
    return app


def _serve_openapi(app: FastAPI) -> None:
    """``/openapi.json`` behind the read dependency: it describes the API, so where reads need a token
    (``PHASECAT_CATALOGUE_READ_REQUIRES_TOKEN``) so does it (``401`` problem+json), as does ``/docs``."""

    def openapi_document() -> JSONResponse:
        return JSONResponse(app.openapi())

    app.add_api_route("/openapi.json", openapi_document, methods=["GET"], include_in_schema=False,
                      dependencies=[Read])


def _fast_routes() -> dict[str, Any]:
    """The GET routes of phase functions by template under their prefix (:class:`.fastpath.CachedVersions`
    labels its answers with them)."""
    prefix = phase_functions.router.prefix
    return {
        route.path.removeprefix(prefix): route
        for route in phase_functions.router.routes
        if isinstance(route, APIRoute) and "GET" in (route.methods or ())
    }


def serve(app: Any, *, host: str, port: int, log_level: str = "info") -> None:
    """Run ``app`` under uvicorn, one worker, without a ``server`` header."""
    import uvicorn

    uvicorn.run(app, host=host, port=port, log_level=log_level, workers=1, server_header=False)


def _add_problem_schema(app: FastAPI, *, reads_open: bool) -> None:
    """Register the Problem schema that error responses reference; mark open reads as such."""
    original = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema:
            return app.openapi_schema
        schema = original()
        comps = schema.setdefault("components", {}).setdefault("schemas", {})
        comps["Problem"] = Problem.model_json_schema(ref_template="#/components/schemas/{model}")
        if reads_open:
            # Every GET is a read: a token is optional there ({} = anonymous allowed).
            for item in schema.get("paths", {}).values():
                get = item.get("get")
                if get and get.get("security"):
                    get["security"] = [{}, *get["security"]]
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]
