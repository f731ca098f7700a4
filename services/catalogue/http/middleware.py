"""The app's ASGI wrapper: security headers, metrics, and the checks that run before any body is read.

Plain ASGI (no ``BaseHTTPMiddleware``), so it adds microseconds, not a task per request:

* writes (any method but GET/HEAD/OPTIONS under ``/api/``) are authenticated from the headers
  alone, before the app reads a byte of the body (an anonymous 100 MB POST costs nothing);
* a body larger than ``max_body_bytes`` answers 413 — at once when ``Content-Length`` says so,
  otherwise as soon as the stream passes the limit;
* every response carries ``X-Content-Type-Options``, ``X-Frame-Options``, a ``Content-Security-Policy``
  and ``Referrer-Policy``; a response that sets its own Content-Security-Policy keeps it (``/docs``
  sets a stricter one, :data:`.apidocs.DOCS_CSP`).
"""

from __future__ import annotations

import time
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from ..settings import TokenEntry
from .deps import check_write
from .problems import HTTPProblem, problem

CSP = b"content-security-policy"
SECURITY_HEADERS: list[tuple[bytes, bytes]] = [
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"no-referrer"),
]
#: the default policy: the pages use inline styles and inline scripts; images may come from a CDN of previews
DEFAULT_CSP = (
    CSP,
    b"default-src 'self'; img-src 'self' data: https:; style-src 'self' 'unsafe-inline'; "
    b"script-src 'self' 'unsafe-inline'; frame-ancestors 'none'; base-uri 'none'; form-action 'self'",
)
_SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "phasecat_catalogue_http_requests_total",
            "HTTP requests by route template and status",
            ["method", "route", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "phasecat_catalogue_http_request_duration_seconds",
            "HTTP request latency",
            ["method", "route"],
            buckets=(0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60),
            registry=self.registry,
        )
        self.published = Counter(
            "phasecat_catalogue_versions_published_total",
            "Channels submitted for publication, by outcome (created / existing)",
            ["outcome"],
            registry=self.registry,
        )
        self.media = Gauge("phasecat_catalogue_media", "Media in the catalogue", registry=self.registry)
        self.versions = Gauge(
            "phasecat_catalogue_versions", "Phase-function versions stored", registry=self.registry
        )


class BodyTooLarge(StarletteHTTPException):
    """Raised while the app reads a body past the limit; the app's handler answers 413 problem+json."""

    def __init__(self, limit: int) -> None:
        super().__init__(413, f"the request body exceeds {limit} bytes, the most this catalogue accepts")


class Guard:
    """Wraps the FastAPI app (see the module docstring)."""

    def __init__(
        self, app: ASGIApp, *, metrics: Metrics, tokens: tuple[TokenEntry, ...], max_body_bytes: int
    ) -> None:
        self.app = app
        self.metrics = metrics
        self.tokens = tokens
        self.max_body_bytes = max_body_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = [500]

        async def send_wrapped(message: Message) -> None:
            if message["type"] == "http.response.start":
                status[0] = message["status"]
                headers = [(k, v) for k, v in message.get("headers", []) if k.lower() != b"server"]
                own_csp = any(k.lower() == CSP for k, _ in headers)
                message["headers"] = headers + SECURITY_HEADERS + ([] if own_csp else [DEFAULT_CSP])
            await send(message)

        try:
            refusal = self._refuse(scope)
            if refusal is not None:
                await refusal(scope, receive, send_wrapped)
                return
            await self.app(scope, self._limited(receive), send_wrapped)
        finally:
            route = scope.get("route")
            template = getattr(route, "path", "unmatched")
            method = scope["method"]
            self.metrics.requests.labels(method, template, str(status[0])).inc()
            self.metrics.latency.labels(method, template).observe(time.perf_counter() - start)

    def _too_large(self) -> Any:
        return problem(
            413, f"the request body exceeds {self.max_body_bytes} bytes, the most this catalogue accepts"
        )

    def _refuse(self, scope: Scope) -> Any:
        """A response for a request refused on its headers alone (None: let it through)."""
        if scope["method"] in _SAFE_METHODS or not scope["path"].startswith("/api/"):
            return None
        headers = {k.lower(): v for k, v in scope["headers"]}
        auth = headers.get(b"authorization")
        try:
            check_write(auth.decode("latin-1") if auth else None, self.tokens)
        except HTTPProblem as exc:
            return problem(exc.status, exc.detail, instance=scope["path"])
        length = headers.get(b"content-length")
        if length is not None:
            try:
                n = int(length)
            except ValueError:
                return problem(400, "Content-Length is not a number")
            if n > self.max_body_bytes:
                return self._too_large()
        return None

    def _limited(self, receive: Receive) -> Receive:
        seen = [0]
        limit = self.max_body_bytes

        async def wrapped() -> Message:
            message = await receive()
            if message["type"] == "http.request":
                seen[0] += len(message.get("body", b""))
                if seen[0] > limit:
                    raise BodyTooLarge(limit)
            return message

        return wrapped
