"""SQLAlchemy 2 tables of the catalogue (all prefixed ``catalogue_``).

The pipeline's job tables (``pipeline_*``) share the database but not this
metadata; the Alembic environment ignores them.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class UTCDateTime(TypeDecorator[datetime]):
    """Timezone-aware UTC datetimes on every backend (SQLite stores naive values)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError(f"naive datetime {value!r}; use an aware UTC datetime")
        return value.astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


def utc_now() -> datetime:
    return datetime.now(UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)


class MediumRow(Base):
    __tablename__ = "catalogue_media"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    slug: Mapped[str] = mapped_column(String(64), unique=True)
    name: Mapped[str] = mapped_column(String(200))
    description: Mapped[str | None] = mapped_column(Text)
    coefficients: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    #: MeasurementConditions' set fields (dilution, temperature_c, …); None when none are recorded
    conditions: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)

    tags: Mapped[list[MediumTagRow]] = relationship(
        back_populates="medium", cascade="all, delete-orphan", lazy="select", order_by="MediumTagRow.tag"
    )


class MediumTagRow(Base):
    __tablename__ = "catalogue_medium_tags"

    medium_id: Mapped[int] = mapped_column(
        ForeignKey("catalogue_media.id", ondelete="CASCADE"), primary_key=True
    )
    tag: Mapped[str] = mapped_column(String(40), primary_key=True, index=True)

    medium: Mapped[MediumRow] = relationship(back_populates="tags")


class MeasurementRow(Base):
    __tablename__ = "catalogue_measurements"
    __table_args__ = (Index("ix_catalogue_measurements_medium_result", "medium_id", "result_key"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    medium_id: Mapped[int] = mapped_column(ForeignKey("catalogue_media.id", ondelete="CASCADE"), index=True)
    campaign: Mapped[str | None] = mapped_column(String(200), index=True)
    rig_id: Mapped[str | None] = mapped_column(String(100), index=True)
    frame_set_id: Mapped[str | None] = mapped_column(String(200))
    frame_sha256: Mapped[list[str]] = mapped_column(JSON, default=list)
    calibration: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    calibration_sha256: Mapped[str | None] = mapped_column(String(64))
    algorithm_version: Mapped[str | None] = mapped_column(String(64))
    method: Mapped[str | None] = mapped_column(String(32))
    parameters: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    quality_flags: Mapped[list[dict[str, Any]]] = mapped_column(JSON, default=list)
    diagnostics: Mapped[list[dict[str, Any]]] = mapped_column(JSON, default=list)
    result_key: Mapped[str | None] = mapped_column(String(64))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)


class PhaseVersionRow(Base):
    """One immutable version of one channel's table; only status fields ever change."""

    __tablename__ = "catalogue_phase_versions"
    __table_args__ = (
        # The unique constraints are what make concurrent publishers safe:
        # a duplicate number or duplicate content fails the insert, and the
        # publisher retries against the committed state.
        UniqueConstraint("medium_id", "channel", "version", name="uq_catalogue_phase_versions_number"),
        UniqueConstraint(
            "medium_id", "channel", "content_sha256", name="uq_catalogue_phase_versions_content"
        ),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    medium_id: Mapped[int] = mapped_column(ForeignKey("catalogue_media.id", ondelete="CASCADE"))
    channel: Mapped[str] = mapped_column(String(1))
    version: Mapped[int] = mapped_column(Integer)
    status: Mapped[str] = mapped_column(String(16))
    retracted_reason: Mapped[str | None] = mapped_column(Text)
    content_sha256: Mapped[str] = mapped_column(String(64))
    theta: Mapped[list[float]] = mapped_column(JSON)
    values: Mapped[list[float]] = mapped_column(JSON)
    sigma: Mapped[list[float] | None] = mapped_column(JSON)
    measured: Mapped[list[bool] | None] = mapped_column(JSON)
    g: Mapped[float] = mapped_column(Float)
    fits: Mapped[list[dict[str, Any]]] = mapped_column(JSON, default=list)
    n_points: Mapped[int] = mapped_column(Integer)
    theta_measured_min: Mapped[float | None] = mapped_column(Float)
    theta_measured_max: Mapped[float | None] = mapped_column(Float)
    parent_version: Mapped[int | None] = mapped_column(Integer)
    measurement_id: Mapped[int | None] = mapped_column(
        ForeignKey("catalogue_measurements.id", ondelete="SET NULL"), index=True
    )
    provenance: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    # Slot for the render worker: object key of a preview image of this version.
    preview_image_key: Mapped[str | None] = mapped_column(String(1024))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)
    published_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    retracted_at: Mapped[datetime | None] = mapped_column(UTCDateTime)

    measurement: Mapped[MeasurementRow | None] = relationship(lazy="joined")


class AliasRow(Base):
    """A movable pointer such as ``latest`` or ``recommended`` to one version of one channel."""

    __tablename__ = "catalogue_aliases"

    medium_id: Mapped[int] = mapped_column(
        ForeignKey("catalogue_media.id", ondelete="CASCADE"), primary_key=True
    )
    channel: Mapped[str] = mapped_column(String(1), primary_key=True)
    name: Mapped[str] = mapped_column(String(32), primary_key=True)
    version: Mapped[int] = mapped_column(Integer)
    revision: Mapped[int] = mapped_column(Integer, default=1)
    updated_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utc_now)


class RevisionRow(Base):
    """One row: a counter every write transaction of the catalogue increments.

    Readers compare it with the value they last saw: unchanged means nothing in the catalogue
    changed, so what they derived from it (a version's state, its ETag) still holds — across
    processes, since every writer goes through the database.
    """

    __tablename__ = "catalogue_revision"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    revision: Mapped[int] = mapped_column(Integer, default=0)
