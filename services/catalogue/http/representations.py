"""Responses built from models and versions (JSON by pydantic-core's serializer, orjson for plain data)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import orjson
from fastapi import Request
from pydantic import BaseModel
from starlette.responses import Response

from phasecat.schemas import Channel
from phasecat.schemas.catalogue import PhaseFunctionVersionPublic

from ..repository import Catalogue
from .etags import BodyCache, cached, if_none_match, version_etag

#: the cache key's representation name of a version's JSON
JSON_VARIANT = "json"

Build = Callable[[PhaseFunctionVersionPublic], tuple[bytes, str]]


def json_bytes(model: BaseModel) -> bytes:
    return model.model_dump_json().encode("utf-8")


def json_response(data: Any, *, status_code: int = 200, headers: dict[str, str] | None = None) -> Response:
    """Plain data as JSON (orjson: datetimes, enums and dataclasses included)."""
    return Response(
        orjson.dumps(data), status_code=status_code, media_type="application/json", headers=headers
    )


def model_json_response(
    model: BaseModel, *, status_code: int = 200, headers: dict[str, str] | None = None
) -> Response:
    return Response(
        json_bytes(model), status_code=status_code, media_type="application/json", headers=headers
    )


def model_response(request: Request, model: BaseModel, *, etag: str | None = None) -> Response:
    """A model as JSON with an ETag (its content hash unless given), honouring If-None-Match."""
    return cached(request, json_bytes(model), "application/json", etag=etag)


def version_headers(etag: str, extra: dict[str, str] | None = None) -> dict[str, str]:
    """The headers of every answer about one representation of a version (200 or 304)."""
    return {"ETag": etag, "Cache-Control": "no-cache", **(extra or {})}


def version_response(
    request: Request,
    catalogue: Catalogue,
    slug: str,
    channel: Channel,
    ref: str | int,
    variant: str,
    build: Build,
    *,
    headers: Callable[[int], dict[str, str]] | None = None,
) -> Response:
    """One representation of one version: one indexed lookup, then 304, a cached body, or a body built once."""
    state = catalogue.version_state(slug, channel, ref)
    tag = version_etag(state, variant)
    base = version_headers(tag, headers(state.version) if headers else None)
    if if_none_match(request, tag):
        return Response(status_code=304, headers=base)
    cache: BodyCache = request.app.state.body_cache
    body, media_type = cache.get_or_build(
        (state.id, variant, tag), lambda: build(catalogue.get_version(slug, channel, state.version))
    )
    return Response(content=body, media_type=media_type, headers=base)
