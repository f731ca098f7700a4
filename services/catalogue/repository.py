"""Storage layer of the catalogue: media, measurements, versions and aliases (rules and SQL, no HTTP).

All rules live here, not in the HTTP adapter:

* versions are numbered 1, 2, 3 … per (medium, channel), gap-free; two
  publishers racing on one pair get n and n+1 (a unique constraint on the
  number plus a retry, and on PostgreSQL a row lock on the medium);
* publishing content whose hash already exists for the pair writes nothing
  and returns the existing version (``created = False``);
* a version's content never changes; only its status moves
  draft → published → retracted (or draft → retracted);
* ``latest`` follows the newest published version; other aliases
  (``recommended`` …) move only on request, guarded by the alias's revision token.

Errors are :mod:`.errors` classes; they carry no protocol status.
"""

from __future__ import annotations

import logging
import random
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import TypeVar

from sqlalchemy import Engine, func, or_, select
from sqlalchemy.exc import IntegrityError, OperationalError
from sqlalchemy.orm import Session, selectinload

from phasecat.schemas import Channel, PhaseFunctionTable, VersionLineage
from phasecat.schemas.catalogue import (
    AliasPublic,
    MediumCreate,
    MediumPhaseFunctions,
    MediumPublic,
    Page,
    PhaseFunctionVersionPublic,
    PhaseFunctionVersionSummary,
    PublishedVersion,
    VersionDiff,
    VersionStatus,
)
from phasecat.schemas.lineage import ResultVersions

from . import mapping
from .db import REVISION_QUERY, ensure_migrated, make_sessionmaker, write_transaction
from .errors import (
    CatalogueError,
    Conflict,
    NotFound,
    PreconditionFailed,
    PreconditionRequired,
)
from .lineage import version_lineage
from .mapping import pick_featured
from .models import AliasRow, MeasurementRow, MediumRow, MediumTagRow, PhaseVersionRow, utc_now
from .publishing import MeasurementInput, check_measurement, follow_latest, has_error_flag, publish_once
from .queries import (
    VersionState,
    aliases_by_version,
    locate,
    media_public,
    medium_or_404,
    result_versions,
    version_row,
    version_state,
)
from .refs import (
    LATEST,
    MAX_PAGE,
    MAX_VERSION,
    RECOMMENDED,
    alias_etag,
    check_slug,
    check_text,
    content_hash,
    decode_cursor,
    encode_cursor,
    etag_matches,
    history_status,
    parse_version_ref,
)
from .tables import check_table

__all__ = [
    "LATEST",
    "MAX_PAGE",
    "MAX_VERSION",
    "RECOMMENDED",
    "Catalogue",
    "CatalogueError",
    "Conflict",
    "MeasurementInput",
    "NotFound",
    "PreconditionFailed",
    "PreconditionRequired",
    "VersionState",
    "alias_etag",
    "content_hash",
    "parse_version_ref",
    "pick_featured",
]

log = logging.getLogger(__name__)

_PUBLISH_ATTEMPTS = 12
_STATES_KEPT = 10_000  # version states remembered per process (a few hundred bytes each)
T = TypeVar("T")


class Catalogue:
    """Operations on one catalogue database (thread-safe; one per process and URL is enough)."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine
        self.sessions = make_sessionmaker(engine)
        # (slug, channel, ref) → (revision it was read at, state); see version_state
        self._states: dict[tuple[str, Channel, int | str], tuple[int, VersionState]] = {}
        self._states_lock = threading.Lock()

    @classmethod
    def from_url(cls, url: str, *, migrate: bool = True) -> Catalogue:
        # lazy: the shared engine only for a repository opened without migrating
        from .db import get_engine

        return cls(ensure_migrated(url) if migrate else get_engine(url))

    def _write(self, op: Callable[[Session], T]) -> T:
        """Run ``op`` in a write transaction, retried when a concurrent writer committed first."""
        for attempt in range(_PUBLISH_ATTEMPTS):
            try:
                with write_transaction(self.sessions) as s:
                    return op(s)
            except (IntegrityError, OperationalError) as exc:
                if attempt + 1 >= _PUBLISH_ATTEMPTS:
                    raise
                log.info("catalogue write raced another writer (%s); retrying", type(exc).__name__)
                time.sleep(min(0.5, 0.005 * 2**attempt) * (0.5 + random.random()))
        raise AssertionError("unreachable")

    # ------------------------------------------------------------ media

    def upsert_medium(self, slug: str, data: MediumCreate) -> tuple[MediumPublic, bool]:
        """Create or replace a medium's descriptive fields; returns (medium, created)."""
        check_slug(slug)
        check_text("name", data.name, max_length=200)
        check_text("description", data.description)
        for field in ("base", "notes", "camera"):
            check_text(f"conditions.{field}", getattr(data.conditions, field, None))
        conditions = data.conditions.model_dump(mode="json", exclude_none=True) if data.conditions else None

        def op(s: Session) -> tuple[MediumPublic, bool]:
            row = s.scalars(select(MediumRow).where(MediumRow.slug == slug).with_for_update()).first()
            created = row is None
            if row is None:
                row = MediumRow(slug=slug, name=data.name, created_at=utc_now())
                s.add(row)
            row.name = data.name
            row.description = data.description
            row.coefficients = {k.value: v.model_dump(mode="json") for k, v in data.coefficients.items()}
            row.conditions = conditions or None
            row.updated_at = utc_now()
            wanted = sorted(set(data.tags))
            row.tags = [t for t in row.tags if t.tag in wanted]
            have = {t.tag for t in row.tags}
            row.tags.extend(MediumTagRow(tag=t) for t in wanted if t not in have)
            s.flush()
            return media_public(s, [row])[0], created

        return self._write(op)

    def get_medium(self, slug: str) -> MediumPublic:
        with self.sessions() as s:
            return media_public(s, [medium_or_404(s, slug)])[0]

    def list_media(
        self,
        *,
        q: str | None = None,
        tag: str | None = None,
        campaign: str | None = None,
        rig: str | None = None,
        cursor: str | None = None,
        limit: int = 50,
    ) -> Page[MediumPublic]:
        """Media ordered by slug; ``q`` matches slug, name, description, tags (case-insensitive)."""
        limit = max(1, min(int(limit), MAX_PAGE))
        for name, value in (("q", q), ("tag", tag), ("campaign", campaign), ("rig", rig)):
            check_text(name, value, max_length=200)
        stmt = select(MediumRow).options(selectinload(MediumRow.tags)).order_by(MediumRow.slug)
        if q and q.strip():
            # Substring match; '%' and '_' in the query are literal characters, not wildcards.
            needle = q.strip().lower()
            tag_match = select(MediumTagRow.medium_id).where(
                func.lower(MediumTagRow.tag).contains(needle, autoescape=True)
            )
            stmt = stmt.where(
                or_(
                    func.lower(MediumRow.slug).contains(needle, autoescape=True),
                    func.lower(MediumRow.name).contains(needle, autoescape=True),
                    func.lower(func.coalesce(MediumRow.description, "")).contains(needle, autoescape=True),
                    MediumRow.id.in_(tag_match),
                )
            )
        if tag:
            stmt = stmt.where(MediumRow.id.in_(select(MediumTagRow.medium_id).where(MediumTagRow.tag == tag)))
        for column, value in ((MeasurementRow.campaign, campaign), (MeasurementRow.rig_id, rig)):
            if value:
                stmt = stmt.where(MediumRow.id.in_(select(MeasurementRow.medium_id).where(column == value)))
        if cursor:
            stmt = stmt.where(MediumRow.slug > decode_cursor(cursor, "after", str))
        with self.sessions() as s:
            rows = list(s.scalars(stmt.limit(limit + 1)))
            more = len(rows) > limit
            rows = rows[:limit]
            items = media_public(s, rows)
        nxt = encode_cursor({"after": rows[-1].slug}) if more and rows else None
        return Page[MediumPublic](items=items, next_cursor=nxt, limit=limit)

    # ------------------------------------------------------------ publish

    def publish(
        self,
        slug: str,
        tables: Sequence[PhaseFunctionTable],
        *,
        status: VersionStatus | str = VersionStatus.PUBLISHED,
        measurement: MeasurementInput | None = None,
        parent_versions: dict[Channel, int] | None = None,
        medium_name: str | None = None,
        force: bool = False,
    ) -> list[PublishedVersion]:
        """Store each table as the next version of its channel (idempotent on content).

        A measurement with an error-severity quality flag is stored as a draft — visible, never
        ``latest`` — unless ``force``: publishing it is then a decision someone made.
        """
        check_slug(slug)
        status = VersionStatus(status)
        if status == VersionStatus.RETRACTED:
            raise CatalogueError("status must be 'draft' or 'published' when publishing, got 'retracted'")
        if not tables:
            raise CatalogueError("nothing to publish: tables is empty")
        channels = [t.channel for t in tables]
        if len(set(channels)) != len(channels):
            raise CatalogueError(f"one table per channel, got {[c.value for c in channels]}")
        for t in tables:
            check_table(t)
        check_text("medium name", medium_name, max_length=200)
        if measurement is not None:
            check_measurement(measurement)
            if status == VersionStatus.PUBLISHED and has_error_flag(measurement) and not force:
                log.info("%s: error-flagged result stored as a draft (not moved to latest)", slug)
                status = VersionStatus.DRAFT
        prepared = [(t.to_unit_sphere(), content_hash(t)) for t in tables]
        # A retry runs against what another publisher committed meanwhile (same number, content or medium).
        return self._write(
            lambda s: publish_once(s, slug, prepared, status, measurement, parent_versions, medium_name)
        )

    # ------------------------------------------------------------ status changes

    def publish_draft(self, slug: str, channel: Channel, version: int) -> PhaseFunctionVersionSummary:
        with self._locked_version(slug, channel, version) as (s, medium, row):
            if row.status != VersionStatus.DRAFT:
                raise Conflict(
                    f"version {version} of {slug}/{channel.value} is {row.status}; only a draft can be published"
                )
            row.status = VersionStatus.PUBLISHED.value
            row.published_at = utc_now()
            follow_latest(s, medium.id, channel.value)
            return mapping.summary(slug, row, aliases_by_version(s, medium.id, channel.value))

    def retract(self, slug: str, channel: Channel, version: int, reason: str) -> PhaseFunctionVersionSummary:
        check_text("reason", reason, max_length=2000)
        with self._locked_version(slug, channel, version) as (s, medium, row):
            if row.status == VersionStatus.RETRACTED:
                raise Conflict(f"version {version} of {slug}/{channel.value} is already retracted")
            row.status = VersionStatus.RETRACTED.value
            row.retracted_reason = reason
            row.retracted_at = utc_now()
            # No alias may keep pointing at a retracted version.
            for alias in s.scalars(
                select(AliasRow).where(
                    AliasRow.medium_id == medium.id,
                    AliasRow.channel == channel.value,
                    AliasRow.version == version,
                )
            ):
                if alias.name != LATEST:
                    s.delete(alias)
            s.flush()
            follow_latest(s, medium.id, channel.value, allow_backward=True)
            return mapping.summary(slug, row, aliases_by_version(s, medium.id, channel.value))

    def set_preview(self, slug: str, channel: Channel, version: int, image_key: str) -> None:
        """Attach a rendered preview (its URL or object-store key) to a version: the render worker's slot.

        The preview is not content: setting it changes the version's ETag, never its content hash.
        """
        with write_transaction(self.sessions) as s:
            row = version_row(s, medium_or_404(s, slug), channel, version)
            row.preview_image_key = image_key

    def get_preview_key(self, slug: str, channel: Channel, version: int) -> str | None:
        """The preview's object key (or URL) attached to a version, None when it has none."""
        return self.version_state(slug, channel, int(version)).preview_image_key

    def featured_previews(self, slugs: Sequence[str]) -> dict[str, tuple[Channel, int]]:
        """Per medium, the version whose preview represents it (two queries for any number of media).

        The ``latest`` version with a preview (G first, then R, B), else the newest version with one
        (drafts included: reviewing drafts is what previews are for).  Media without a preview are absent.
        """
        if not slugs:
            return {}
        with self.sessions() as s:
            rows = s.execute(
                select(
                    MediumRow.slug,
                    PhaseVersionRow.channel,
                    PhaseVersionRow.version,
                    PhaseVersionRow.created_at,
                )
                .join(MediumRow, MediumRow.id == PhaseVersionRow.medium_id)
                .where(MediumRow.slug.in_(list(slugs)), PhaseVersionRow.preview_image_key.is_not(None))
            ).all()
            latest = {
                (slug, ch, v)
                for slug, ch, v in s.execute(
                    select(MediumRow.slug, AliasRow.channel, AliasRow.version)
                    .join(MediumRow, MediumRow.id == AliasRow.medium_id)
                    .where(MediumRow.slug.in_(list(slugs)), AliasRow.name == LATEST)
                )
            }
        return pick_featured(
            [
                (str(slug), Channel(ch), int(v), created, (slug, ch, v) in latest)
                for slug, ch, v, created in rows
            ]
        )

    # ------------------------------------------------------------ aliases

    def get_alias(self, slug: str, channel: Channel, name: str) -> AliasPublic:
        with self.sessions() as s:
            medium = medium_or_404(s, slug)
            alias = s.get(AliasRow, (medium.id, channel.value, name))
            if alias is None:
                raise NotFound(f"{slug}/{channel.value} has no alias {name!r}")
            return mapping.alias_public(slug, alias)

    def move_alias(
        self, slug: str, channel: Channel, name: str, version: int, *, if_match: str | None
    ) -> AliasPublic:
        """Move (or create) an alias (:meth:`put_alias` without saying which)."""
        return self.put_alias(slug, channel, name, version, if_match=if_match)[0]

    def put_alias(
        self, slug: str, channel: Channel, name: str, version: int, *, if_match: str | None
    ) -> tuple[AliasPublic, bool]:
        """Move (or create) an alias; returns (alias, created).

        An existing alias moves only when ``if_match`` (a list of revision tokens, ``*`` for any)
        names its current revision token (:func:`.refs.alias_etag`).
        """
        with self._locked_version(slug, channel, version) as (s, medium, target):
            if target.status != VersionStatus.PUBLISHED:
                raise Conflict(
                    f"an alias can only point at a published version; {version} is {target.status}"
                )
            alias = s.get(AliasRow, (medium.id, channel.value, name))
            created = alias is None
            if alias is None:
                if if_match is not None and if_match.strip() != "" and not etag_matches(if_match, None):
                    raise PreconditionFailed(f"alias {name!r} does not exist yet; If-Match cannot match")
                alias = AliasRow(
                    medium_id=medium.id,
                    channel=channel.value,
                    name=name,
                    version=version,
                    revision=1,
                    updated_at=utc_now(),
                )
                s.add(alias)
            else:
                if if_match is None:
                    raise PreconditionRequired(f"moving alias {name!r} needs If-Match with its current ETag")
                if not etag_matches(if_match, alias_etag(alias.revision)):
                    raise PreconditionFailed(
                        f"alias {name!r} moved meanwhile (now revision {alias.revision}); GET it and retry"
                    )
                if alias.version != version:
                    alias.version = version
                    alias.revision += 1
                    alias.updated_at = utc_now()
            s.flush()
            return mapping.alias_public(slug, alias), created

    # ------------------------------------------------------------ reads

    def get_version(
        self, slug: str, channel: Channel, ref: str | int | None = None
    ) -> PhaseFunctionVersionPublic:
        """A version with its table and measurement (two queries)."""
        with self.sessions() as s:
            row = locate(s, slug, channel, parse_version_ref(ref))
            return mapping.version_public(slug, row, aliases_by_version(s, row.medium_id, row.channel))

    def version_state(self, slug: str, channel: Channel, ref: str | int | None = None) -> VersionState:
        """What a version's representations depend on besides its immutable content (no table).

        One primary-key lookup of the catalogue's revision; while it is the one the state was read
        at, the remembered state still holds (every write, from any process, bumps it). Otherwise one
        indexed query (:func:`.queries.version_state`).
        """
        parsed = parse_version_ref(ref)
        key = (slug, channel, parsed)
        with self.engine.connect() as conn:
            revision = conn.execute(REVISION_QUERY).scalar()
            found = self._states.get(key)
            if found is not None and found[0] == revision:
                return found[1]
            state = version_state(conn, slug, channel, parsed)
        if revision is not None:
            with self._states_lock:
                self._states[key] = (int(revision), state)
                while len(self._states) > _STATES_KEPT:
                    self._states.pop(next(iter(self._states)))
        return state

    def get_all_channels(self, slug: str, ref: str | int | None = None) -> MediumPhaseFunctions:
        parsed = parse_version_ref(ref)
        with self.sessions() as s:
            medium = medium_or_404(s, slug)
            items = []
            for ch in Channel:
                number = parsed if isinstance(parsed, int) else self._alias_target(s, medium.id, ch, parsed)
                if number is None:
                    continue
                try:
                    row = version_row(s, medium, ch, number)
                except NotFound:
                    continue
                items.append(mapping.version_public(slug, row, aliases_by_version(s, medium.id, ch.value)))
            if not items:
                raise NotFound(f"{slug} has no channel at version {parsed!r}")
            return MediumPhaseFunctions(medium=slug, version=str(parsed), channels=items)

    def list_versions(
        self, slug: str, channel: Channel, *, cursor: str | None = None, limit: int = 50, status: str | None = None
    ) -> Page[PhaseFunctionVersionSummary]:
        """A channel's history, newest first; only the versions of ``status`` (``draft``, ``published``,
        ``retracted``) unless it is None or ``all``."""
        limit = max(1, min(int(limit), MAX_PAGE))
        status = history_status(status)
        with self.sessions() as s:
            medium = medium_or_404(s, slug)
            stmt = (
                select(PhaseVersionRow)
                .where(PhaseVersionRow.medium_id == medium.id, PhaseVersionRow.channel == channel.value)
                .order_by(PhaseVersionRow.version.desc())
            )
            if cursor:
                stmt = stmt.where(PhaseVersionRow.version < decode_cursor(cursor, "before", int))
            if status is not None:
                stmt = stmt.where(PhaseVersionRow.status == status)
            rows = list(s.scalars(stmt.limit(limit + 1)))
            more = len(rows) > limit
            rows = rows[:limit]
            aliases = aliases_by_version(s, medium.id, channel.value)
            items = [mapping.summary(slug, r, aliases) for r in rows]
        nxt = encode_cursor({"before": rows[-1].version}) if more and rows else None
        return Page[PhaseFunctionVersionSummary](items=items, next_cursor=nxt, limit=limit)

    def diff(self, slug: str, channel: Channel, a: str | int, b: str | int) -> VersionDiff:
        """Per-angle difference b − a on b's grid, with combined uncertainty (:func:`.diff.version_diff`)."""
        # lazy: NumPy (~0.15 s to import) only for a diff, not for the other reads
        from .diff import version_diff

        return version_diff(self.get_version(slug, channel, a), self.get_version(slug, channel, b))

    def lineage(self, slug: str, channel: Channel, ref: str | int | None = None) -> VersionLineage:
        """Everything behind a version, its typed parent edges included (:func:`.lineage.version_lineage`)."""
        with self.sessions() as s:
            return version_lineage(s, slug, channel, ref)

    def result_versions(self, slug: str, result_key: str) -> ResultVersions:
        """The newest version per channel published from one extraction result (:func:`.queries.result_versions`)."""
        with self.sessions() as s:
            return result_versions(s, slug, result_key)

    def stats(self) -> dict[str, int]:
        with self.sessions() as s:
            return {
                "media": int(s.scalar(select(func.count(MediumRow.id))) or 0),
                "versions": int(s.scalar(select(func.count(PhaseVersionRow.id))) or 0),
            }

    # ------------------------------------------------------------ internals

    @contextmanager
    def _locked_version(
        self, slug: str, channel: Channel, version: int
    ) -> Iterator[tuple[Session, MediumRow, PhaseVersionRow]]:
        """A write transaction holding the medium's row lock, with the version's row (404 if missing)."""
        with write_transaction(self.sessions) as s:
            medium = medium_or_404(s, slug, lock=True)
            yield s, medium, version_row(s, medium, channel, version)

    @staticmethod
    def _alias_target(s: Session, medium_id: int, channel: Channel, name: str) -> int | None:
        alias = s.get(AliasRow, (medium_id, channel.value, name))
        return None if alias is None else alias.version
