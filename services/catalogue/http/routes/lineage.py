"""What stands behind a version, and which versions an extraction result became:

* ``GET /api/v1/media/{slug}/phase-functions/{channel}/versions/{version}/lineage`` — frames, calibration
  and its hash, algorithm and options, coefficients, conditions, quality flags, parents and the reason for
  each, and the typed parent edges (see :mod:`phasecat.services.catalogue.lineage`);
* ``GET /api/v1/media/{slug}/results/{result_key}/versions`` — the newest version per channel published
  from one extraction result (what a re-extraction names as the parents of its new versions).
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path
from starlette.responses import Response

from phasecat.schemas import Channel, VersionLineage
from phasecat.schemas.lineage import ResultVersions

from ..deps import CatalogueDep, Read, SlugPath, VersionNumber
from ..links import API
from ..problems import READ_ERRORS
from ..representations import model_json_response

router = APIRouter(prefix=f"{API}/media/{{slug}}", tags=["phase functions"])
#: an extraction result's key as the catalogue stores it (a SHA-256 in hex from the pipeline)
ResultKey = Annotated[str, Path(pattern=r"^[A-Za-z0-9._:-]{1,200}$", description="extraction result key")]


@router.get(
    "/phase-functions/{channel}/versions/{version}/lineage",
    response_model=VersionLineage,
    responses=READ_ERRORS,
    dependencies=[Read],
    description="Everything behind a version: its frames, calibration, algorithm and options, coefficients, "
    "quality flags, parent versions and the reason for each; a combined version lists its per-rig parents. "
    "`edges` holds the same links typed (parent, child, kind, reason).",
)
def get_lineage(catalogue: CatalogueDep, slug: SlugPath, channel: Channel, version: VersionNumber) -> Response:
    return model_json_response(catalogue.lineage(slug, channel, version))


@router.get(
    "/results/{result_key}/versions",
    response_model=ResultVersions,
    responses=READ_ERRORS,
    dependencies=[Read],
    description="The newest version per channel published from one extraction result (none when the "
    "catalogue holds no version of it, or no such medium).",
)
def get_result_versions(catalogue: CatalogueDep, slug: SlugPath, result_key: ResultKey) -> Response:
    return model_json_response(catalogue.result_versions(slug, result_key))
