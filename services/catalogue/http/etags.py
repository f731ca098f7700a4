"""ETags, conditional requests and the cache of rendered version bodies.

A version's content is immutable, so each representation of it is a function
of its :class:`~..queries.VersionState` (status fields, preview, aliases) and
the representation's name.  The ETag hashes exactly those; the body is
rendered once per (version id, representation, ETag) and kept in a bounded
LRU cache, so a repeated GET costs one indexed query and a dictionary lookup,
and a matching ``If-None-Match`` answers 304 without building anything.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable
from functools import lru_cache

from fastapi import Request
from starlette.responses import Response

from phasecat.schemas import SCHEMA_VERSION, canonical_sha256

from ..queries import VersionState
from ..refs import alias_etag, etag_matches

__all__ = ["BodyCache", "alias_etag", "cached", "etag_matches", "if_none_match", "tag_in", "version_etag"]

#: bytes of rendered bodies kept per app (a 2 000-point JSON version is ~100 kB)
CACHE_BYTES = 64 * 1024 * 1024


@lru_cache(maxsize=8192)
def version_etag(state: VersionState, variant: str) -> str:
    """Strong ETag of one representation (``variant``: json, png, csv-None, …) of a version (memoised:
    a state is immutable, and the repository hands out the same one while nothing changed)."""
    basis = [
        SCHEMA_VERSION,
        state.id,
        state.content_sha256,
        state.status,
        state.retracted_reason,
        state.published_at.isoformat() if state.published_at else None,
        state.retracted_at.isoformat() if state.retracted_at else None,
        state.preview_image_key,
        sorted(state.aliases),
    ]
    return f'"v-{canonical_sha256(basis)[:40]}-{variant}"'


def if_none_match(request: Request, etag: str) -> bool:
    """RFC 9110 If-None-Match: weak comparison, ``*`` matches; every header line counts."""
    return tag_in(request.headers.getlist("if-none-match"), etag)


def tag_in(values: list[str], etag: str) -> bool:
    """Whether any If-None-Match header line in ``values`` matches ``etag`` (weakly; ``*`` matches)."""
    if not values:
        return False
    bare = etag.removeprefix("W/")
    return any(
        tag == "*" or tag.removeprefix("W/") == bare
        for v in values
        for tag in (t.strip() for t in v.split(","))
    )


def if_match_header(request: Request) -> str | None:
    """Every If-Match line joined into one list (a client may send several); None without any."""
    values = request.headers.getlist("if-match")
    return ", ".join(values) if values else None


def cached(
    request: Request, body: bytes, media_type: str, *, etag: str | None = None, **headers: str
) -> Response:
    """A response with an ETag (content hash unless given) that honours If-None-Match."""
    tag = etag or '"' + hashlib.sha256(body).hexdigest()[:40] + '"'
    base = {"ETag": tag, "Cache-Control": "no-cache", **headers}
    if if_none_match(request, tag):
        return Response(status_code=304, headers=base)
    return Response(content=body, media_type=media_type, headers=base)


class BodyCache:
    """LRU of rendered bodies keyed by (version id, representation, ETag), bounded in bytes; thread-safe."""

    def __init__(self, max_bytes: int = CACHE_BYTES) -> None:
        self.max_bytes = max_bytes
        self._items: OrderedDict[tuple[int, str, str], tuple[bytes, str]] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key: tuple[int, str, str]) -> tuple[bytes, str] | None:
        """The cached body of ``key`` (a hit), or None (not counted: the caller builds it elsewhere)."""
        with self._lock:
            found = self._items.get(key)
            if found is not None:
                self._items.move_to_end(key)
                self.hits += 1
            return found

    def get_or_build(
        self, key: tuple[int, str, str], build: Callable[[], tuple[bytes, str]]
    ) -> tuple[bytes, str]:
        found = self.get(key)
        if found is not None:
            return found
        with self._lock:
            self.misses += 1
        value = build()  # outside the lock: two builders of one key both produce the same bytes
        if len(value[0]) > self.max_bytes // 4:
            return value  # too large to be worth evicting others for
        with self._lock:
            if key not in self._items:
                self._items[key] = value
                self._bytes += len(value[0])
            while self._bytes > self.max_bytes and self._items:
                _, (old, _) = self._items.popitem(last=False)
                self._bytes -= len(old)
        return value
