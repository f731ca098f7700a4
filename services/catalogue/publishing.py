"""Publishing: the transaction that stores tables as new versions, and the ``latest`` rule.

Functions of an open write session (the repository owns the transaction and its retries).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from phasecat.schemas import Channel, PhaseFunctionTable
from phasecat.schemas.catalogue import PublishedVersion, VersionStatus

from . import mapping
from .errors import CatalogueError
from .models import AliasRow, MeasurementRow, MediumRow, PhaseVersionRow, utc_now
from .refs import LATEST, check_text, measured_range

log = logging.getLogger(__name__)


@dataclass
class MeasurementInput:
    """What the catalogue keeps about the measurement behind a publish."""

    campaign: str | None = None
    rig_id: str | None = None
    frame_set_id: str | None = None
    frame_sha256: list[str] = field(default_factory=list)
    calibration: dict[str, Any] | None = None
    calibration_sha256: str | None = None
    algorithm_version: str | None = None
    method: str | None = None
    parameters: dict[str, Any] = field(default_factory=dict)
    quality_flags: list[dict[str, Any]] = field(default_factory=list)
    diagnostics: list[dict[str, Any]] = field(default_factory=list)
    result_key: str | None = None
    provenance: dict[str, Any] | None = None


def has_error_flag(m: MeasurementInput) -> bool:
    """Whether the measurement carries a quality flag of severity ``error``."""
    return any(str(f.get("severity")) == "error" for f in m.quality_flags)


def check_measurement(m: MeasurementInput) -> None:
    """Every text field of a measurement is storable (no NUL, valid Unicode, bounded)."""
    for name in (
        "campaign",
        "rig_id",
        "frame_set_id",
        "calibration_sha256",
        "algorithm_version",
        "method",
        "result_key",
    ):
        check_text(name, getattr(m, name), max_length=200)
    for i, sha in enumerate(m.frame_sha256):
        check_text(f"frame_sha256[{i}]", sha, max_length=200)


def publish_once(
    s: Session,
    slug: str,
    prepared: list[tuple[PhaseFunctionTable, str]],
    status: VersionStatus,
    measurement: MeasurementInput | None,
    parent_versions: dict[Channel, int] | None,
    medium_name: str | None,
) -> list[PublishedVersion]:
    medium = s.scalars(select(MediumRow).where(MediumRow.slug == slug).with_for_update()).first()
    if medium is None:
        now = utc_now()
        medium = MediumRow(
            slug=slug, name=medium_name or slug, coefficients={}, created_at=now, updated_at=now
        )
        s.add(medium)
        s.flush()
    measurement_row: MeasurementRow | None = None
    out: list[PublishedVersion] = []
    for table, digest in prepared:
        ch = table.channel.value
        existing = s.scalars(
            select(PhaseVersionRow).where(
                PhaseVersionRow.medium_id == medium.id,
                PhaseVersionRow.channel == ch,
                PhaseVersionRow.content_sha256 == digest,
            )
        ).first()
        if existing is not None:
            if status == VersionStatus.PUBLISHED and existing.status == VersionStatus.DRAFT:
                existing.status = VersionStatus.PUBLISHED.value
                existing.published_at = utc_now()
                follow_latest(s, medium.id, ch)
            out.append(mapping.published(slug, existing, created=False))
            continue
        if measurement is not None and measurement_row is None:
            measurement_row = store_measurement(s, medium.id, measurement)
        row = new_version(s, medium, table, digest, status, measurement_row, measurement, parent_versions)
        if status == VersionStatus.PUBLISHED:
            follow_latest(s, medium.id, ch)
        out.append(mapping.published(slug, row, created=True))
    if any(v.created for v in out):
        medium.updated_at = utc_now()
    return out


def new_version(
    s: Session,
    medium: MediumRow,
    table: PhaseFunctionTable,
    digest: str,
    status: VersionStatus,
    measurement_row: MeasurementRow | None,
    measurement: MeasurementInput | None,
    parent_versions: dict[Channel, int] | None,
) -> PhaseVersionRow:
    """Insert the next version of the table's channel (a duplicate number fails the flush)."""
    ch = table.channel.value
    newest = s.scalar(
        select(func.max(PhaseVersionRow.version)).where(
            PhaseVersionRow.medium_id == medium.id, PhaseVersionRow.channel == ch
        )
    )
    number = (newest or 0) + 1
    parent = (parent_versions or {}).get(table.channel, newest)
    if parent is not None and not (1 <= parent < number):
        raise CatalogueError(f"parent_version {parent} of channel {ch} does not exist (newest is {newest})")
    provenance = table.provenance.model_dump(mode="json") if table.provenance else None
    if provenance is None and measurement is not None:
        provenance = measurement.provenance
    now = utc_now()
    rng = measured_range(table.theta, table.measured)
    row = PhaseVersionRow(
        medium_id=medium.id,
        channel=ch,
        version=number,
        status=status.value,
        content_sha256=digest,
        theta=list(table.theta),
        values=list(table.values),
        sigma=None if table.sigma is None else list(table.sigma),
        measured=None if table.measured is None else list(table.measured),
        g=table.g,
        fits=[f.model_dump(mode="json") for f in table.fits],
        n_points=len(table.theta),
        parent_version=parent,
        measurement_id=measurement_row.id if measurement_row else None,
        provenance=provenance,
        created_at=now,
        published_at=now if status == VersionStatus.PUBLISHED else None,
        theta_measured_min=rng[0] if rng else None,
        theta_measured_max=rng[1] if rng else None,
    )
    s.add(row)
    s.flush()
    return row


def store_measurement(s: Session, medium_id: int, m: MeasurementInput) -> MeasurementRow:
    if m.result_key:
        found = s.scalars(
            select(MeasurementRow).where(
                MeasurementRow.medium_id == medium_id, MeasurementRow.result_key == m.result_key
            )
        ).first()
        if found is not None:
            return found
    row = MeasurementRow(
        medium_id=medium_id, **mapping.measurement_fields(m), quality_flags=m.quality_flags, created_at=utc_now()
    )
    s.add(row)
    s.flush()
    return row


def follow_latest(s: Session, medium_id: int, channel: str, *, allow_backward: bool = False) -> None:
    """Point ``latest`` at the newest published version (or drop it when none is left)."""
    newest = s.scalar(
        select(func.max(PhaseVersionRow.version)).where(
            PhaseVersionRow.medium_id == medium_id,
            PhaseVersionRow.channel == channel,
            PhaseVersionRow.status == VersionStatus.PUBLISHED.value,
        )
    )
    alias = s.get(AliasRow, (medium_id, channel, LATEST))
    if newest is None:
        if alias is not None:
            s.delete(alias)
        return
    if alias is None:
        s.add(
            AliasRow(
                medium_id=medium_id,
                channel=channel,
                name=LATEST,
                version=newest,
                revision=1,
                updated_at=utc_now(),
            )
        )
    elif alias.version != newest and (newest > alias.version or allow_backward):
        alias.version = newest
        alias.revision += 1
        alias.updated_at = utc_now()
