"""Files of a version: exports (JSON, CSV, NPZ, Mitsuba, MCX), plots and the rendered preview; a whole
medium's renderer export (Mitsuba 3 scene file, JSON, CSV)."""

from __future__ import annotations

import hashlib
import logging
import re
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request
from starlette.responses import Response

from phasecat.schemas import Channel
from phasecat.schemas.catalogue import PhaseFunctionVersionPublic
from phasecat.services.stores import ChecksumMismatch, StoreUnavailable
from phasecat.services.stores import NotFound as StoreNotFound

from ... import exports, plots
from ...errors import Conflict, NotFound
from ..deps import (
    CatalogueDep,
    ChannelVersionDep,
    Read,
    SettingsDep,
    SlugPath,
    StoreDep,
    VersionNumber,
    VersionRef,
)
from ..etags import cached, if_none_match
from ..links import API
from ..problems import READ_ERRORS, StoreUnavailableError, problem_responses
from ..representations import version_response

log = logging.getLogger(__name__)

router = APIRouter(prefix=f"{API}/media/{{slug}}")

#: how long a client or proxy may reuse a preview before revalidating it (a re-render replaces it)
PREVIEW_MAX_AGE_S = 60
_PREVIEW_NAME = re.compile(r"(?:^|/)([0-9a-f]{64})\.png$")
_PNG: dict[int | str, dict[str, Any]] = {
    200: {"content": {"image/png": {}}, "description": "PNG plot"},
    **READ_ERRORS,
}


def preview_sha256(key: str) -> str | None:
    """The SHA-256 a content-addressed preview key (``previews/ab/<sha256>.png``) names, else None."""
    m = _PREVIEW_NAME.search(key)
    return m.group(1) if m else None


@router.get(
    "/phase-functions/{channel}/export",
    tags=["exports"],
    response_class=Response,
    responses={
        200: {
            "description": "the export file",
            "content": {
                "application/json": {},
                "text/csv": {},
                "application/octet-stream": {},
                "application/xml": {},
            },
        },
        **READ_ERRORS,
    },
    dependencies=[Read],
    description="json: the version record; csv: θ, p, σ, measured; npz: NumPy arrays; "
    "mitsuba: a Mitsuba 3 tabphase element on a regular cosθ grid (−1 → +1), as fine as the forward peak needs "
    "(the grid, its accuracy and any truncated peak fraction are in its header); "
    "mcx: an MCX invcdf table (cosθ at u = linspace(0, 1, n)). All in sr⁻¹ with ∫p dω = 1.",
)
def export(
    request: Request,
    catalogue: CatalogueDep,
    at: ChannelVersionDep,
    format: Annotated[str, Query(pattern="^(json|csv|npz|mitsuba|mcx)$")] = "json",
    n: Annotated[int | None, Query(ge=2, le=exports.MAX_N, description="grid size (mitsuba, mcx)")] = None,
) -> Response:
    def build(v: PhaseFunctionVersionPublic) -> tuple[bytes, str]:
        return exports.render(v, format, n=n), exports.FORMATS[format][0]

    def disposition(number: int) -> dict[str, str]:
        name = f"{at.slug}_{at.channel.value}_v{number}.{exports.FORMATS[format][1]}"
        return {"Content-Disposition": f'attachment; filename="{name}"'}

    return version_response(
        request, catalogue, at.slug, at.channel, at.version, f"{format}-{n}", build, headers=disposition
    )


@router.get(
    "/phase-functions/{channel}/plot.png",
    tags=["plots"],
    response_class=Response,
    responses=_PNG,
    dependencies=[Read],
)
def plot_channel(request: Request, catalogue: CatalogueDep, at: ChannelVersionDep) -> Response:
    def build(v: PhaseFunctionVersionPublic) -> tuple[bytes, str]:
        title = f"{at.slug} · {at.channel.value} · v{v.version} ({v.status.value})"
        return plots.plot_png([v], title=title), "image/png"

    return version_response(request, catalogue, at.slug, at.channel, at.version, "png", build)


@router.get("/plot.png", tags=["plots"], response_class=Response, responses=_PNG, dependencies=[Read])
def plot_medium(
    request: Request, catalogue: CatalogueDep, slug: SlugPath, version: VersionRef = "latest"
) -> Response:
    allc = catalogue.get_all_channels(slug, version)
    return cached(request, plots.plot_png(allc.channels, title=f"{slug} · {version}"), "image/png")


@router.get(
    "/export",
    tags=["exports"],
    response_class=Response,
    responses={
        200: {"description": "the renderer export", "content": {"application/xml": {}, "application/json": {},
                                                                 "text/csv": {}}},
        **READ_ERRORS,
        **problem_responses(409),
    },
    dependencies=[Read],
    description="The medium for renderers: per channel R, G, B its phase function (sr⁻¹, ∫p dω = 1) and σt, σs "
    "(mm⁻¹) as measured and at the liquid's own concentration (× the dilution its measurement states). "
    "mitsuba: a Mitsuba 3 scene file with one homogeneous medium (tabphase) per channel — render once per "
    "channel and keep that channel; json: the document; csv: theta_deg, p_R, p_G, p_B under a header with σt, σs.",
)
def export_medium(
    request: Request,
    catalogue: CatalogueDep,
    slug: SlugPath,
    version: VersionRef = "latest",
    format: Annotated[str, Query(pattern="^(mitsuba|json|csv)$")] = "mitsuba",
    unit_mm: Annotated[float, Query(gt=0, le=1e6, description="millimetres per scene unit (mitsuba)")] = 1.0,
) -> Response:
    allc = catalogue.get_all_channels(slug, version)
    try:
        data = exports.render_medium(allc, catalogue.get_medium(slug), format, unit_mm=unit_mm)
    except ValueError as exc:
        raise Conflict(str(exc)) from None  # the medium's record lacks what the export needs
    name = exports.medium_export_name(slug, version, format)
    return cached(request, data, exports.MEDIUM_FORMATS[format][0],
                  **{"Content-Disposition": f'attachment; filename="{name}"'})


@router.get(
    "/phase-functions/{channel}/versions/{version}/preview.png",
    tags=["plots"],
    response_class=Response,
    responses={
        200: {"content": {"image/png": {}}, "description": "the rendered preview (PNG)"},
        307: {"description": "the preview lives at an external URL (Location)"},
        **READ_ERRORS,
        **problem_responses(503),
    },
    dependencies=[Read],
    description="The render worker's preview image of a version (Mitsuba, the version's table and the "
    "medium's σt, σs). 404 when it has none yet. ETag: the PNG's SHA-256.",
)
def preview(
    request: Request,
    catalogue: CatalogueDep,
    settings: SettingsDep,
    store: StoreDep,
    slug: SlugPath,
    channel: Channel,
    version: VersionNumber,
) -> Response:
    key = catalogue.get_preview_key(slug, channel, version)
    if key is None:
        raise NotFound(f"{slug}/{channel.value} v{version} has no rendered preview yet")
    if key.startswith(("http://", "https://")):
        return Response(status_code=307, headers={"Location": key})
    scope = "public" if not settings.catalogue_read_requires_token else "private"
    caching = {"Cache-Control": f"{scope}, max-age={PREVIEW_MAX_AGE_S}, must-revalidate"}
    sha = preview_sha256(key)
    if sha is not None and if_none_match(request, f'"{sha}"'):
        return Response(status_code=304, headers={"ETag": f'"{sha}"', **caching})
    try:
        data = store.get_verified(key, sha) if sha else store.get_bytes(key)
    except StoreNotFound:
        raise NotFound(
            f"the preview of {slug}/{channel.value} v{version} is missing from the object store"
        ) from None
    except (StoreUnavailable, ChecksumMismatch) as exc:
        log.warning("preview %s unreadable: %s", key, type(exc).__name__)
        raise StoreUnavailableError(
            "the object store holding the previews cannot serve this one now"
        ) from None
    etag = f'"{sha or hashlib.sha256(data).hexdigest()}"'
    return cached(request, data, "image/png", etag=etag, **caching)
