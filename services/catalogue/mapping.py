"""Rows → public schemas.  Pure functions of what the repository fetched: no SQL, no HTTP."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from phasecat.schemas import (
    Channel,
    ChannelCoefficients,
    MeasurementConditions,
    PhaseFit,
    PhaseFunctionTable,
    PhaseNormalization,
    Provenance,
    QualityFlag,
)
from phasecat.schemas.catalogue import (
    AliasPublic,
    ChannelSummary,
    MeasurementPublic,
    MediumPublic,
    PhaseFunctionVersionPublic,
    PhaseFunctionVersionSummary,
    PublishedVersion,
    VersionStatus,
)

from .http.links import preview_url
from .models import AliasRow, MeasurementRow, MediumRow, PhaseVersionRow


def summary_fields(slug: str, row: PhaseVersionRow, aliases: dict[int, list[str]]) -> dict[str, Any]:
    """The fields every representation of a version shares (``aliases``: version → alias names)."""
    rng = (
        (row.theta_measured_min, row.theta_measured_max)
        if row.theta_measured_min is not None and row.theta_measured_max is not None
        else None
    )
    return {
        "medium": slug,
        "channel": Channel(row.channel),
        "version": row.version,
        "status": VersionStatus(row.status),
        "retracted_reason": row.retracted_reason,
        "content_sha256": row.content_sha256,
        "g": row.g,
        "n_points": row.n_points,
        "theta_measured": rng,
        "parent_version": row.parent_version,
        "aliases": aliases.get(row.version, []),
        "measurement_id": row.measurement_id,
        "method": row.measurement.method if row.measurement is not None else None,
        "quality_flags": [QualityFlag.model_validate(q) for q in row.measurement.quality_flags]
        if row.measurement is not None
        else [],
        "preview_image_url": preview_url(slug, Channel(row.channel), row.version, row.preview_image_key),
        "created_at": row.created_at,
        "published_at": row.published_at,
        "retracted_at": row.retracted_at,
    }


def summary(slug: str, row: PhaseVersionRow, aliases: dict[int, list[str]]) -> PhaseFunctionVersionSummary:
    return PhaseFunctionVersionSummary(**summary_fields(slug, row, aliases))


def table(row: PhaseVersionRow) -> PhaseFunctionTable:
    """The stored table (always ∫p dω = 1)."""
    return PhaseFunctionTable(
        channel=Channel(row.channel),
        theta=row.theta,
        values=row.values,
        sigma=row.sigma,
        measured=row.measured,
        normalization=PhaseNormalization.UNIT_SPHERE,
        g=row.g,
        fits=[PhaseFit.model_validate(f) for f in row.fits],
        provenance=None if row.provenance is None else Provenance.model_validate(row.provenance),
    )


#: the fields a measurement row copies from a MeasurementInput and shows in a MeasurementPublic as they are
MEASUREMENT_FIELDS = (
    "campaign", "rig_id", "frame_set_id", "calibration", "calibration_sha256", "algorithm_version", "method",
    "parameters", "diagnostics", "result_key",
)


def measurement_fields(m: Any) -> dict[str, Any]:
    """:data:`MEASUREMENT_FIELDS` of a measurement row or input, with its frame hashes."""
    return {**{f: getattr(m, f) for f in MEASUREMENT_FIELDS}, "frame_sha256": list(m.frame_sha256)}


def measurement(m: MeasurementRow | None) -> MeasurementPublic | None:
    if m is None:
        return None
    return MeasurementPublic(
        id=m.id,
        **measurement_fields(m),
        quality_flags=[QualityFlag.model_validate(q) for q in m.quality_flags],
        created_at=m.created_at,
    )


def version_public(
    slug: str, row: PhaseVersionRow, aliases: dict[int, list[str]]
) -> PhaseFunctionVersionPublic:
    return PhaseFunctionVersionPublic(
        **summary_fields(slug, row, aliases), table=table(row), measurement=measurement(row.measurement)
    )


def published(slug: str, row: PhaseVersionRow, *, created: bool) -> PublishedVersion:
    return PublishedVersion(
        medium=slug,
        channel=Channel(row.channel),
        version=row.version,
        status=VersionStatus(row.status),
        content_sha256=row.content_sha256,
        created=created,
    )


def alias_public(slug: str, alias: AliasRow) -> AliasPublic:
    return AliasPublic(
        medium=slug,
        channel=Channel(alias.channel),
        name=alias.name,
        version=alias.version,
        revision=alias.revision,
        updated_at=alias.updated_at,
    )


def medium_public(
    row: MediumRow,
    *,
    counts: dict[str, int],
    aliases: dict[str, dict[str, int]],
    campaigns: set[str],
    rigs: set[str],
) -> MediumPublic:
    """A medium with its per-channel version counts and aliases (channel value → …)."""
    return MediumPublic(
        slug=row.slug,
        name=row.name,
        description=row.description,
        tags=[t.tag for t in row.tags],
        coefficients={Channel(k): ChannelCoefficients.model_validate(v) for k, v in row.coefficients.items()},
        conditions=MeasurementConditions.model_validate(row.conditions) if row.conditions else None,
        campaigns=sorted(campaigns),
        rigs=sorted(rigs),
        channels=[
            ChannelSummary(channel=ch, versions=counts[ch.value], aliases=aliases.get(ch.value, {}))
            for ch in Channel
            if counts.get(ch.value)
        ],
        created_at=row.created_at,
        updated_at=row.updated_at,
    )


#: the channel whose preview stands for a medium first (the eye weighs green most)
FEATURED_ORDER = (Channel.G, Channel.R, Channel.B)


def pick_featured(
    candidates: Sequence[tuple[str, Channel, int, Any, bool]],
) -> dict[str, tuple[Channel, int]]:
    """(slug, channel, version, created_at, is latest) of versions with a preview → the featured one per slug."""
    best: dict[str, tuple[Any, tuple[Channel, int]]] = {}
    for slug, ch, version, created, is_latest in candidates:
        order = FEATURED_ORDER.index(ch)
        # latest first (in channel order), then the newest; the channel order breaks ties
        newest = -created.timestamp() if created is not None else 0.0
        rank = (0, order, 0.0, -version) if is_latest else (1, newest, order, -version)
        if slug not in best or rank < best[slug][0]:
            best[slug] = (rank, (ch, version))
    return {slug: pick for slug, (_, pick) in best.items()}
