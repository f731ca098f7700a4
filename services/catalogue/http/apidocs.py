"""The interactive API docs at ``/docs``: Swagger UI 5 (it renders OpenAPI 3.1), served by the app.

Nothing comes from a CDN, so the docs work on a closed network: Swagger UI's files are vendored under
``static/swagger-ui/`` (its ``README.md`` names the version and the licence) and mounted with the
starter script ``static/docs-init.js`` at :data:`DOCS_STATIC`.

* The page links each asset with ``?v=`` and the first characters of its SHA-256, so an asset asked
  for with its current digest is cached for a year (``immutable``) and a changed file is a new URL;
  without the digest (or with a stale one) the answer must be revalidated (``ETag``, ``304``).
* The page sets its own :data:`DOCS_CSP`, stricter than the app's default: scripts and styles from this
  server only, none inline, no ``eval``; requests (the spec, "Try it out") to this server only.
"""

from __future__ import annotations

import hashlib
import html
import os
from functools import cache
from pathlib import Path

from fastapi.responses import HTMLResponse
from starlette.responses import Response
from starlette.staticfiles import StaticFiles
from starlette.types import Scope

#: the folder of the vendored Swagger UI and the starter script
STATIC_DIR = Path(__file__).resolve().parents[1] / "static"
#: where :data:`STATIC_DIR` is mounted
DOCS_STATIC = "/docs-static"
#: the files the page loads, relative to :data:`STATIC_DIR`
CSS, BUNDLE, STARTER, ICON = (
    "swagger-ui/swagger-ui.css",
    "swagger-ui/swagger-ui-bundle.js",
    "docs-init.js",
    "swagger-ui/favicon-32x32.png",
)
#: the docs page's Content-Security-Policy: nothing inline, no ``eval``, nothing from elsewhere. Swagger UI
#: styles its elements through the DOM (which ``style-src`` does not govern), draws its icons from
#: ``data:`` SVGs and fetches the spec and "Try it out" requests from this server.
DOCS_CSP = (
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data:; connect-src 'self'; "
    "frame-ancestors 'none'; base-uri 'none'; form-action 'self'"
)
IMMUTABLE = "public, max-age=31536000, immutable"
REVALIDATE = "no-cache"
#: content types by suffix (not the platform's MIME table, which may lack or misname some)
_TYPES = {
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".png": "image/png",
}


@cache
def asset_digest(name: str) -> str:
    """The first 12 hex digits of the SHA-256 of ``STATIC_DIR / name`` (read once per process)."""
    return hashlib.sha256((STATIC_DIR / name).read_bytes()).hexdigest()[:12]


def asset_url(name: str) -> str:
    return f"{DOCS_STATIC}/{name}?v={asset_digest(name)}"


def docs_page(openapi_url: str = "/openapi.json", title: str = "Phasecat catalogue — API") -> HTMLResponse:
    """The page: Swagger UI's stylesheet and bundle, then the starter script, which reads the spec's
    address from ``data-openapi-url``."""
    body = f"""<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{html.escape(title)}</title>
<link rel="icon" type="image/png" href="{asset_url(ICON)}">
<link rel="stylesheet" href="{asset_url(CSS)}">
</head>
<body>
<div id="swagger-ui" data-openapi-url="{html.escape(openapi_url)}"></div>
<script src="{asset_url(BUNDLE)}"></script>
<script src="{asset_url(STARTER)}"></script>
</body>
</html>
"""
    return HTMLResponse(body, headers={"cache-control": REVALIDATE, "content-security-policy": DOCS_CSP})


class DocsAssets(StaticFiles):
    """:data:`STATIC_DIR` with explicit content types and the caching described in the module docstring."""

    def __init__(self) -> None:
        super().__init__(directory=STATIC_DIR)

    def file_response(
        self, full_path: str | os.PathLike[str], stat_result: os.stat_result, scope: Scope, status_code: int = 200
    ) -> Response:
        response = super().file_response(full_path, stat_result, scope, status_code)
        path = Path(full_path)
        kind = _TYPES.get(path.suffix)
        if kind is not None and response.status_code == 200:
            response.headers["content-type"] = kind
        name = path.resolve().relative_to(STATIC_DIR).as_posix()
        fresh = f"v={asset_digest(name)}".encode() in scope.get("query_string", b"").split(b"&")
        response.headers["cache-control"] = IMMUTABLE if fresh else REVALIDATE
        return response
