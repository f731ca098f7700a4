"""The repository's lookups by name: a medium by slug, a version by number or alias.

:func:`version_state` is the hot path of every read of a version: one
indexed query (the alias, the version and the aliases pointing at it in one
join), no table, no ORM objects.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import Connection, Executable, bindparam, func, select
from sqlalchemy.orm import Session, aliased

from phasecat.schemas import Channel
from phasecat.schemas.catalogue import MediumPublic
from phasecat.schemas.lineage import ResultVersions, VersionRef

from . import mapping
from .errors import NotFound
from .models import AliasRow, MeasurementRow, MediumRow, PhaseVersionRow
from .refs import check_slug


@dataclass(frozen=True)
class VersionState:
    """A version's identity and mutable status fields: every representation of it is a function of these
    and of its immutable content."""

    id: int
    medium: str
    channel: Channel
    version: int
    content_sha256: str
    status: str
    retracted_reason: str | None
    published_at: datetime | None
    retracted_at: datetime | None
    preview_image_key: str | None
    aliases: tuple[str, ...]


def medium_or_404(s: Session, slug: str, *, lock: bool = False) -> MediumRow:
    check_slug(slug)
    stmt = select(MediumRow).where(MediumRow.slug == slug)
    if lock:
        stmt = stmt.with_for_update()
    row = s.scalars(stmt).first()
    if row is None:
        raise NotFound(f"no medium {slug!r}")
    return row


def version_row(s: Session, medium: MediumRow, channel: Channel, version: int) -> PhaseVersionRow:
    row = s.scalars(
        select(PhaseVersionRow).where(
            PhaseVersionRow.medium_id == medium.id,
            PhaseVersionRow.channel == channel.value,
            PhaseVersionRow.version == version,
        )
    ).first()
    if row is None:
        raise NotFound(f"{medium.slug}/{channel.value} has no version {version}")
    return row


def _missing(s: Session | Connection, slug: str, channel: Channel, ref: int | str) -> NotFound:
    """Say precisely what is missing: the medium, the alias or the version."""
    medium_id = s.execute(select(MediumRow.id).where(MediumRow.slug == slug)).scalar()
    if medium_id is None:
        return NotFound(f"no medium {slug!r}")
    if isinstance(ref, str):
        return NotFound(f"{slug}/{channel.value} has no alias {ref!r} (no published version yet?)")
    return NotFound(f"{slug}/{channel.value} has no version {ref}")


def _points_at(alias: Any) -> Any:
    """The join condition of an (aliased) alias row and the version row it points at."""
    v = PhaseVersionRow
    return (alias.medium_id == v.medium_id) & (alias.channel == v.channel) & (alias.version == v.version)


def _through_alias(stmt: Any, name: Any) -> Any:
    """``stmt`` over versions joined to the alias ``name`` (a value or a bind parameter) pointing at them."""
    target = aliased(AliasRow)
    return stmt.join(target, _points_at(target) & (target.name == name))


def _by_ref(stmt, channel: Channel, ref: int | str):  # type: ignore[no-untyped-def]
    """Restrict a statement over versions ⋈ media to one channel and a number or alias."""
    stmt = stmt.where(PhaseVersionRow.channel == channel.value)
    if isinstance(ref, int):
        return stmt.where(PhaseVersionRow.version == ref)
    return _through_alias(stmt, ref)


def locate(s: Session, slug: str, channel: Channel, ref: int | str) -> PhaseVersionRow:
    """The version row of (slug, channel, number or alias) in one query; errors name what is missing."""
    check_slug(slug)
    stmt = (
        select(PhaseVersionRow)
        .join(MediumRow, MediumRow.id == PhaseVersionRow.medium_id)
        .where(MediumRow.slug == slug)
    )
    row: PhaseVersionRow | None = s.scalars(_by_ref(stmt, channel, ref)).first()
    if row is None:
        raise _missing(s, slug, channel, ref)
    return row


def _state_statement(by_alias: bool) -> Executable:
    """The version-state query, built once: parameters ``slug``, ``channel`` and ``ref`` (number or alias)."""
    v = PhaseVersionRow
    pointing = aliased(AliasRow)
    stmt = (
        select(
            v.id,
            v.version,
            v.content_sha256,
            v.status,
            v.retracted_reason,
            v.published_at,
            v.retracted_at,
            v.preview_image_key,
            pointing.name,
        )
        .join(MediumRow, MediumRow.id == v.medium_id)
        .outerjoin(pointing, _points_at(pointing))
        .where(MediumRow.slug == bindparam("slug"), v.channel == bindparam("channel"))
    )
    if not by_alias:
        return stmt.where(v.version == bindparam("ref"))
    joined: Executable = _through_alias(stmt, bindparam("ref"))
    return joined


# Built at import: constructing the statement costs more than running it (SQLAlchemy then reuses
# the compiled form from its cache).
_STATE_BY_NUMBER = _state_statement(by_alias=False)
_STATE_BY_ALIAS = _state_statement(by_alias=True)


def version_state(conn: Connection, slug: str, channel: Channel, ref: int | str) -> VersionState:
    """The :class:`VersionState` of (slug, channel, number or alias): one query on the unique indexes."""
    check_slug(slug)
    stmt = _STATE_BY_NUMBER if isinstance(ref, int) else _STATE_BY_ALIAS
    rows = conn.execute(stmt, {"slug": slug, "channel": channel.value, "ref": ref}).all()
    if not rows:
        raise _missing(conn, slug, channel, ref)
    first = rows[0]
    return VersionState(
        id=first.id,
        medium=slug,
        channel=channel,
        version=first.version,
        content_sha256=first.content_sha256,
        status=first.status,
        retracted_reason=first.retracted_reason,
        published_at=first.published_at,
        retracted_at=first.retracted_at,
        preview_image_key=first.preview_image_key,
        aliases=tuple(sorted(r.name for r in rows if r.name is not None)),
    )


def aliases_by_version(s: Session, medium_id: int, channel: str) -> dict[int, list[str]]:
    out: dict[int, list[str]] = {}
    for a in s.scalars(select(AliasRow).where(AliasRow.medium_id == medium_id, AliasRow.channel == channel)):
        out.setdefault(a.version, []).append(a.name)
    for names in out.values():
        names.sort()
    return out


def media_public(s: Session, rows: list[MediumRow]) -> list[MediumPublic]:
    """Media with their channels' counts, aliases, campaigns and rigs (three queries for any number)."""
    if not rows:
        return []
    ids = [r.id for r in rows]
    counts: dict[int, dict[str, int]] = {}
    for mid, ch, n in s.execute(
        select(PhaseVersionRow.medium_id, PhaseVersionRow.channel, func.count())
        .where(PhaseVersionRow.medium_id.in_(ids))
        .group_by(PhaseVersionRow.medium_id, PhaseVersionRow.channel)
    ):
        counts.setdefault(mid, {})[ch] = int(n)
    aliases: dict[int, dict[str, dict[str, int]]] = {}
    for a in s.scalars(select(AliasRow).where(AliasRow.medium_id.in_(ids))):
        aliases.setdefault(a.medium_id, {}).setdefault(a.channel, {})[a.name] = a.version
    camp: dict[int, set[str]] = {}
    rigs: dict[int, set[str]] = {}
    for mid, c, rig in s.execute(
        select(MeasurementRow.medium_id, MeasurementRow.campaign, MeasurementRow.rig_id).where(
            MeasurementRow.medium_id.in_(ids)
        )
    ):
        if c:
            camp.setdefault(mid, set()).add(c)
        if rig:
            rigs.setdefault(mid, set()).add(rig)
    return [
        mapping.medium_public(
            r,
            counts=counts.get(r.id, {}),
            aliases=aliases.get(r.id, {}),
            campaigns=camp.get(r.id, set()),
            rigs=rigs.get(r.id, set()),
        )
        for r in rows
    ]


def result_versions(s: Session, slug: str, result_key: str) -> ResultVersions:
    """The newest version per channel published from the extraction result ``result_key`` (none for a medium
    the catalogue does not hold)."""
    check_slug(slug)
    rows = s.execute(
        select(PhaseVersionRow.channel, func.max(PhaseVersionRow.version))
        .join(MeasurementRow, PhaseVersionRow.measurement_id == MeasurementRow.id)
        .join(MediumRow, PhaseVersionRow.medium_id == MediumRow.id)
        .where(MediumRow.slug == slug, MeasurementRow.result_key == result_key)
        .group_by(PhaseVersionRow.channel)
    ).all()
    found = {Channel(c): int(v) for c, v in rows}
    return ResultVersions(medium=slug, result_key=result_key, versions=[
        VersionRef(medium=slug, channel=ch, version=found[ch]) for ch in Channel if ch in found])
