"""Publish extraction results into the catalogue, in-process (used by the pipeline workers).

``publish_extraction_result(result, database_url=…)`` stores each channel of an
``ExtractionResult`` as the next version of (medium, channel).  It is
idempotent: a redelivered task publishes identical content and gets the
existing versions back with ``created = False``.
"""

from __future__ import annotations

from phasecat.schemas import Channel, ExtractionResult, canonical_sha256
from phasecat.schemas.catalogue import PublishedVersion, PublishRequest, VersionStatus

from .repository import Catalogue, CatalogueError, MeasurementInput


def measurement_from_result(result: ExtractionResult) -> MeasurementInput:
    """What the catalogue keeps about the measurement behind an extraction."""
    prov = result.provenance
    cal = result.calibration
    return MeasurementInput(
        campaign=result.campaign or (prov.campaign if prov else None),
        rig_id=(cal.rig_id if cal else None) or (prov.rig_id if prov else None),
        frame_set_id=result.frame_set_id,
        frame_sha256=list(prov.frame_sha256) if prov else [],
        calibration=cal.model_dump(mode="json") if cal else None,
        calibration_sha256=(prov.calibration_sha256 if prov and prov.calibration_sha256 else None)
        or (canonical_sha256(cal) if cal else None),
        algorithm_version=result.algorithm_version,
        method=result.method.value,
        # the measurement conditions given to the extraction (e.g. the dilution) are kept with its parameters
        parameters={**(dict(prov.parameters) if prov else {}),
                    **({"conditions": result.conditions.compact()} if result.conditions else {})},
        quality_flags=[q.model_dump(mode="json") for q in result.quality_flags],
        diagnostics=[d.model_dump(mode="json") for d in result.diagnostics],
        result_key=result.result_key,
        provenance=prov.model_dump(mode="json") if prov else None,
    )


def measurement_from_request(req: PublishRequest) -> MeasurementInput:
    prov = req.provenance
    return MeasurementInput(
        campaign=req.campaign or (prov.campaign if prov else None),
        rig_id=req.rig_id or (prov.rig_id if prov else None),
        frame_sha256=list(prov.frame_sha256) if prov else [],
        calibration_sha256=prov.calibration_sha256 if prov else None,
        algorithm_version=prov.algorithm_version if prov else None,
        method=prov.method if prov else None,
        parameters=dict(req.parameters) if req.parameters is not None else dict(prov.parameters) if prov else {},
        quality_flags=[q.model_dump(mode="json") for q in req.quality_flags],
        provenance=prov.model_dump(mode="json") if prov else None,
    )


def publish_body(
    catalogue: Catalogue,
    slug: str,
    body: ExtractionResult | PublishRequest,
    *,
    status: VersionStatus,
    force: bool = False,
    medium_name: str | None = None,
) -> list[PublishedVersion]:
    """Publish what a client posts, an ``ExtractionResult`` or a ``PublishRequest``, into ``slug``
    (the HTTP route and the embedded CLI both go through here)."""
    if isinstance(body, ExtractionResult):
        return catalogue.publish(slug, body.channels, status=status, measurement=measurement_from_result(body),
                                 medium_name=medium_name, force=force)
    return catalogue.publish(slug, body.tables, status=status, measurement=measurement_from_request(body),
                             parent_versions=body.parent_version, medium_name=medium_name, force=force)


def publish_extraction_result(
    result: ExtractionResult,
    *,
    database_url: str,
    status: str = "draft",
    medium_name: str | None = None,
    force: bool = False,
    parent_versions: dict[Channel, int] | None = None,
) -> list[PublishedVersion]:
    """Store every channel of ``result`` as a new version of ``result.medium`` (created if new).

    ``status`` is ``"draft"`` or ``"published"``; ``medium_name`` names a medium
    that does not exist yet (its slug otherwise); ``parent_versions`` names, per channel, the version
    a re-extraction supersedes (the newest one otherwise).  Migrates the database on
    first use in this process.  A result with an error-severity flag stays a draft unless ``force``.
    Raises ``ValueError`` when the result names no
    medium or the status is invalid.
    """
    if result.medium is None:
        raise ValueError("ExtractionResult.medium is None: the catalogue needs the medium's slug")
    try:
        wanted = VersionStatus(status)
    except ValueError:
        raise ValueError(f"status must be 'draft' or 'published', got {status!r}") from None
    catalogue = Catalogue.from_url(database_url)
    # Each version keeps the result's complete provenance (frames, calibration hash, conditions, reason,
    # parents): that is what lineage shows.  Content hashes exclude provenance, so this changes no identity.
    tables = result.channels
    if result.provenance is not None:
        tables = [t.model_copy(update={"provenance": result.provenance}) for t in tables]
    try:
        return catalogue.publish(
            result.medium,
            tables,
            status=wanted,
            measurement=measurement_from_result(result),
            medium_name=medium_name,
            force=force,
            parent_versions=parent_versions,
        )
    except CatalogueError as exc:
        raise ValueError(exc.detail) from None
