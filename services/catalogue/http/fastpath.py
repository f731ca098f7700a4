"""A pure-ASGI fast path for the hottest read: a version's JSON whose body is already rendered.

``GET /api/v1/media/{slug}/phase-functions/{channel}[?version=REF]`` and
``GET …/{channel}/versions/{n}`` are answered here without FastAPI's routing, dependency solving or
parameter models when

* the request carries no ``Authorization`` header and reads need no token (anything about tokens is
  left to the routes' dependencies),
* the path and the query are exactly one of those two shapes with valid values (the slug, channel and
  reference patterns of :mod:`.deps`), and
* the version exists and its rendered body is in the :class:`~.etags.BodyCache`, or ``If-None-Match``
  matches its ETag (a 304 needs no body at all).

Everything else — a first read, an unknown medium, a malformed parameter, a token — falls through
to the FastAPI route, which validates, answers errors as problem+json and fills the cache.  The
answer is byte-for-byte the route's: the same :func:`.representations.version_headers` and cache
entry.  Freshness is the repository's: :meth:`~..repository.Catalogue.version_state` reads the
catalogue's revision (one primary-key lookup, bumped by every write from any process) before it
trusts a remembered ``latest``.  Both paths cost one database round trip; this one saves the
framework's per-request work, which on a 17 kB cached body is most of the time left.
"""

from __future__ import annotations

import re
from typing import Any
from urllib.parse import parse_qsl

from starlette.concurrency import run_in_threadpool
from starlette.responses import Response
from starlette.types import ASGIApp, Receive, Scope, Send

from phasecat.schemas import Channel
from phasecat.schemas.common import SLUG_PATTERN

from ..errors import CatalogueError
from ..refs import parse_version_ref
from .deps import VERSION_REF_PATTERN
from .etags import BodyCache, tag_in, version_etag
from .links import API
from .representations import JSON_VARIANT, version_headers

_SLUG = SLUG_PATTERN.strip("^$")
#: (slug, channel, version number or None) of the two routes served here
_PATH = re.compile(
    rf"^{re.escape(API)}/media/(?P<slug>{_SLUG})/phase-functions/(?P<channel>[RGB])"
    r"(?:/versions/(?P<number>[1-9][0-9]{0,8}))?$"
)
_REF = re.compile(VERSION_REF_PATTERN)


class CachedVersions:
    """ASGI wrapper serving cached version bodies (see the module docstring); ``state`` is the app's
    ``app.state`` (catalogue, settings, body cache), ``routes`` the FastAPI routes it stands in for,
    by path template (so metrics label its answers like theirs)."""

    def __init__(self, app: ASGIApp, *, state: Any, routes: dict[str, Any]) -> None:
        self.app = app
        self.state = state
        self.routes = routes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["method"] == "GET":
            response = await self._answer(scope)
            if response is not None:
                await response(scope, receive, send)
                return
        await self.app(scope, receive, send)

    async def _answer(self, scope: Scope) -> Response | None:
        """The cached answer, or None to let the route handle the request."""
        m = _PATH.match(scope["path"])
        catalogue = self.state.catalogue
        if m is None or catalogue is None or self.state.settings.catalogue_read_requires_token:
            return None
        ref = self._ref(m.group("number"), scope["query_string"])
        inm: list[str] = []
        for key, value in scope["headers"]:
            if key == b"authorization":
                return None
            if key == b"if-none-match":
                inm.append(value.decode("latin-1"))
        if ref is None:
            return None
        slug, channel = m.group("slug"), Channel(m.group("channel"))
        try:
            state = await run_in_threadpool(catalogue.version_state, slug, channel, ref)
        except CatalogueError:
            return None  # the route says precisely what is missing
        tag = version_etag(state, JSON_VARIANT)
        headers = version_headers(tag)
        if inm and tag_in(inm, tag):
            response = Response(status_code=304, headers=headers)
        else:
            cache: BodyCache = self.state.body_cache
            found = cache.get((state.id, JSON_VARIANT, tag))
            if found is None:
                return None
            response = Response(content=found[0], media_type=found[1], headers=headers)
        template = "/{channel}/versions/{version}" if m.group("number") else "/{channel}"
        scope["route"] = self.routes.get(template)
        return response

    @staticmethod
    def _ref(number: str | None, query: bytes) -> int | str | None:
        """The version reference of the path or of a query that holds nothing but ``version``."""
        pairs = parse_qsl(query.decode("latin-1"), keep_blank_values=True) if query else []
        if number is not None:
            return None if pairs else int(number)
        if not pairs:
            return parse_version_ref(None)
        if len(pairs) != 1 or pairs[0][0] != "version" or not _REF.match(pairs[0][1]):
            return None
        try:
            return parse_version_ref(pairs[0][1])
        except CatalogueError:
            return None
