"""``/api/v1/media/{slug}/phase-functions``: publish, read, list, publish drafts, retract, diff."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any, Literal, TypeVar

from fastapi import APIRouter, Body, Query, Request
from starlette.responses import Response

from phasecat.schemas import Channel, ExtractionResult
from phasecat.schemas.catalogue import (
    MediumPhaseFunctions,
    Page,
    PhaseFunctionVersionPublic,
    PhaseFunctionVersionSummary,
    PublishRequest,
    PublishResponse,
    RetractRequest,
    VersionDiff,
    VersionStatus,
)

from ...errors import CatalogueError
from ...publish import publish_body
from ..deps import (
    VERSION_REF_PATTERN,
    CatalogueDep,
    ChannelVersionDep,
    Cursor,
    Limit,
    Read,
    SlugPath,
    VersionNumber,
    VersionRef,
    Write,
)
from ..links import API
from ..middleware import Metrics
from ..problems import READ_ERRORS, WRITE_ERRORS
from ..representations import JSON_VARIANT, json_bytes, model_json_response, model_response, version_response

router = APIRouter(prefix=f"{API}/media/{{slug}}/phase-functions", tags=["phase functions"])
Endpoint = TypeVar("Endpoint", bound=Callable[..., Any])
RefQuery = Annotated[str, Query(pattern=VERSION_REF_PATTERN, max_length=32)]
#: which versions a history lists (``all``: every one)
HistoryStatus = Literal["published", "draft", "retracted", "all"]


def _as_json(v: PhaseFunctionVersionPublic) -> tuple[bytes, str]:
    return json_bytes(v), "application/json"


@router.get("", response_model=MediumPhaseFunctions, responses=READ_ERRORS, dependencies=[Read])
def get_all_channels(
    request: Request, catalogue: CatalogueDep, slug: SlugPath, version: VersionRef = "latest"
) -> Response:
    return model_response(request, catalogue.get_all_channels(slug, version))


@router.post(
    "",
    response_model=PublishResponse,
    status_code=200,
    responses={201: {"model": PublishResponse, "description": "at least one new version"}, **WRITE_ERRORS},
    dependencies=[Write],
)
def publish(
    request: Request,
    catalogue: CatalogueDep,
    slug: SlugPath,
    body: Annotated[ExtractionResult | PublishRequest, Body(discriminator="kind")],
    status: Annotated[
        VersionStatus, Query(description="status of new versions: draft or published")
    ] = VersionStatus.PUBLISHED,
    force: Annotated[
        bool,
        Query(description="publish (and move latest) even when the result carries an error-severity flag"),
    ] = False,
) -> Response:
    """Store the tables as new versions.  A result with an error-severity quality flag is stored as a
    draft (visible, not ``latest``) unless ``force=true``."""
    if status == VersionStatus.RETRACTED:
        raise CatalogueError("status must be 'draft' or 'published'")
    if isinstance(body, ExtractionResult) and body.medium is not None and body.medium != slug:
        raise CatalogueError(f"result is for medium {body.medium!r}, posted to {slug!r}")
    items = publish_body(catalogue, slug, body, status=status, force=force)
    created = sum(v.created for v in items)
    metrics: Metrics = request.app.state.metrics
    metrics.published.labels("created").inc(created)
    metrics.published.labels("existing").inc(len(items) - created)
    return model_json_response(PublishResponse(items=items), status_code=201 if created else 200)


@router.get(
    "/{channel}", response_model=PhaseFunctionVersionPublic, responses=READ_ERRORS, dependencies=[Read]
)
def get_phase_function(request: Request, catalogue: CatalogueDep, at: ChannelVersionDep) -> Response:
    return version_response(request, catalogue, at.slug, at.channel, at.version, JSON_VARIANT, _as_json)


@router.get(
    "/{channel}/versions",
    response_model=Page[PhaseFunctionVersionSummary],
    responses=READ_ERRORS,
    dependencies=[Read],
)
def list_versions(
    request: Request,
    catalogue: CatalogueDep,
    slug: SlugPath,
    channel: Channel,
    cursor: Cursor = None,
    limit: Limit = 50,
    status: Annotated[HistoryStatus, Query(
        description="the versions listed: published (the default), draft, retracted or all")] = "published",
) -> Response:
    return model_response(request, catalogue.list_versions(slug, channel, cursor=cursor, limit=limit, status=status))


@router.get(
    "/{channel}/versions/{version}",
    response_model=PhaseFunctionVersionPublic,
    responses=READ_ERRORS,
    dependencies=[Read],
    description="A version by number. Versions are immutable: PUT, PATCH and DELETE answer 405.",
)
def get_version(
    request: Request,
    catalogue: CatalogueDep,
    slug: SlugPath,
    channel: Channel,
    version: VersionNumber,
) -> Response:
    return version_response(request, catalogue, slug, channel, version, JSON_VARIANT, _as_json)


def _status_change(action: str, description: str) -> Callable[[Endpoint], Endpoint]:
    """``POST …/{channel}/versions/{version}/{action}``: a write that moves a version's status."""
    return router.post(
        f"/{{channel}}/versions/{{version}}/{action}",
        response_model=PhaseFunctionVersionSummary,
        responses=WRITE_ERRORS,
        dependencies=[Write],
        description=description,
    )


@_status_change("publish", "Publish a draft (409 for any other status).")
def publish_draft(
    catalogue: CatalogueDep, slug: SlugPath, channel: Channel, version: VersionNumber
) -> Response:
    return model_json_response(catalogue.publish_draft(slug, channel, version))


@_status_change(
    "retract", "Retract a version with a reason; its content stays readable. 409 if already retracted."
)
def retract(
    catalogue: CatalogueDep, slug: SlugPath, channel: Channel, version: VersionNumber, body: RetractRequest
) -> Response:
    return model_json_response(catalogue.retract(slug, channel, version, body.reason))


@router.get("/{channel}/diff", response_model=VersionDiff, responses=READ_ERRORS, dependencies=[Read])
def diff(
    request: Request,
    catalogue: CatalogueDep,
    slug: SlugPath,
    channel: Channel,
    from_: Annotated[str, Query(alias="from", pattern=VERSION_REF_PATTERN, max_length=32)],
    to: RefQuery = "latest",
) -> Response:
    return model_response(request, catalogue.diff(slug, channel, from_, to))
