"""Dependencies of the routes (``Annotated`` types): the catalogue, the store, authentication, and the
validated path and query parameters.  (The body cache is read from ``app.state`` by
:func:`.representations.version_response`: one dependency less on the hottest path.)"""

from __future__ import annotations

import hmac
from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import Depends, Path, Query, Request
from fastapi.security import HTTPBearer

from phasecat.schemas import Channel
from phasecat.schemas.catalogue import ALIAS_PATTERN
from phasecat.schemas.common import SLUG_PATTERN
from phasecat.services.stores import ObjectStore

from ..refs import MAX_VERSION
from ..repository import Catalogue
from ..settings import CatalogueSettings, TokenEntry, token_digest
from .problems import Forbidden, Unauthorized

VERSION_REF_PATTERN = r"^(?:[1-9][0-9]{0,8}|[a-z][a-z0-9-]{0,31})$"  # numbers below 10⁹
#: query strings a client may search with: printable text, no NUL or other control characters
TEXT_PATTERN = r"^[^\x00-\x1f\x7f]*$"

SlugPath = Annotated[str, Path(pattern=SLUG_PATTERN, min_length=1, max_length=64, description="medium slug")]
VersionRef = Annotated[
    str,
    Query(
        pattern=VERSION_REF_PATTERN,
        max_length=32,
        description="a version number or an alias (latest, recommended)",
    ),
]
VersionNumber = Annotated[int, Path(ge=1, le=MAX_VERSION)]
AliasName = Annotated[str, Path(pattern=ALIAS_PATTERN, max_length=32)]
Limit = Annotated[int, Query(ge=1, le=200)]
Cursor = Annotated[
    str | None,
    Query(max_length=512, pattern=r"^[A-Za-z0-9_-]*$", description="next_cursor of the previous page"),
]


@dataclass(frozen=True)
class ChannelVersion:
    """A version of one medium's channel as a read names it: a number or an alias (``latest`` by default)."""

    slug: str
    channel: Channel
    version: str


async def channel_version(slug: SlugPath, channel: Channel, version: VersionRef = "latest") -> ChannelVersion:
    return ChannelVersion(slug, channel, version)


#: the ``{slug}``, ``{channel}`` and ``?version=`` of a read of one channel
ChannelVersionDep = Annotated[ChannelVersion, Depends(channel_version)]


def search_text(max_length: int, description: str | None = None) -> Any:
    """A free-text query parameter: bounded, without control characters (NUL included)."""
    return Query(max_length=max_length, pattern=TEXT_PATTERN, description=description)


_bearer = HTTPBearer(auto_error=False, description="API token from PHASECAT_API_TOKENS")

# The dependencies below are ``async`` although they await nothing: FastAPI runs a plain ``def``
# dependency in the thread pool, one hop per dependency and request, which costs more than they do.
# Catalogue and store are opened on first use only (normally the lifespan has opened the catalogue).


async def get_settings(request: Request) -> CatalogueSettings:
    settings: CatalogueSettings = request.app.state.settings
    return settings


async def get_catalogue(request: Request) -> Catalogue:
    state = request.app.state
    c: Catalogue | None = state.catalogue
    if c is None:  # used without the lifespan (e.g. a bare ASGI transport)
        s: CatalogueSettings = state.settings
        c = state.catalogue = Catalogue.from_url(s.database_url, migrate=s.catalogue_auto_migrate)
    return c


async def get_store(request: Request) -> ObjectStore:
    """The object store, opened on first use (only a preview needs it)."""
    state = request.app.state
    st: ObjectStore | None = state.store
    if st is None:
        from phasecat.services.stores import open_store

        st = state.store = open_store(state.settings.resolved_store_url())
    return st


SettingsDep = Annotated[CatalogueSettings, Depends(get_settings)]
CatalogueDep = Annotated[Catalogue, Depends(get_catalogue)]
StoreDep = Annotated[ObjectStore, Depends(get_store)]


# ---------------------------------------------------------------- authentication


def token_scopes(authorization: str | None, tokens: tuple[TokenEntry, ...]) -> frozenset[str] | None:
    """Scopes of the bearer token in an Authorization header; None without one; Unauthorized if unknown."""
    if not authorization:
        return None
    scheme, _, token = authorization.partition(" ")
    token = token.strip()
    if scheme.lower() != "bearer" or not token:
        raise Unauthorized("Authorization must be 'Bearer <token>'")
    digest = token_digest(token)
    found = None
    for entry in tokens:
        if hmac.compare_digest(digest, entry.digest):
            found = entry
    if found is None:
        raise Unauthorized("token not recognised")
    return found.scopes


def check_write(authorization: str | None, tokens: tuple[TokenEntry, ...]) -> None:
    """Raise unless the header carries a token with the ``write`` scope."""
    scopes = token_scopes(authorization, tokens)
    if scopes is None:
        hint = "" if tokens else " (none are configured: set PHASECAT_API_TOKENS)"
        raise Unauthorized("writing needs a bearer token with the 'write' scope" + hint)
    if "write" not in scopes:
        raise Forbidden("token lacks the 'write' scope")


async def require_read(request: Request, _: Any = Depends(_bearer)) -> None:
    tokens: tuple[TokenEntry, ...] = request.app.state.tokens
    header = request.headers.get("authorization")
    if not request.app.state.settings.catalogue_read_requires_token:
        if header:
            token_scopes(header, tokens)  # a wrong token is an error even where none is needed
        return
    scopes = token_scopes(header, tokens)
    if scopes is None:
        raise Unauthorized("reading this catalogue needs a bearer token with the 'read' scope")
    if "read" not in scopes:
        raise Forbidden("token lacks the 'read' scope")


async def require_write(request: Request, _: Any = Depends(_bearer)) -> None:
    check_write(request.headers.get("authorization"), request.app.state.tokens)


Read = Depends(require_read)
Write = Depends(require_write)
