"""Request and response bodies of the catalogue HTTP API.

The catalogue stores, per (medium, colour channel), numbered versions of a
tabulated phase function: 1, 2, 3 … per pair, gap-free, immutable once
published.  ``latest`` and ``recommended`` are movable aliases.  Every table
served here is normalised to ∫ p dω = 1 (sr⁻¹, ``unit_sphere``).
"""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Annotated, Any, Generic, Literal, TypeVar

from pydantic import Field

from .common import SCHEMA_VERSION, Channel, FiniteFloat, PhasecatModel, Sha256, Slug
from .messages import QualityFlag
from .phase import PhaseFunctionTable
from .records import ChannelCoefficients, MeasurementConditions, Provenance

#: Lower-case tag: letters, digits, '.', '_' and '-' (no spaces, never a path).
TAG_PATTERN = r"^[a-z0-9][a-z0-9._-]{0,39}$"
Tag = Annotated[str, Field(pattern=TAG_PATTERN, min_length=1, max_length=40)]

#: Alias name: a lower-case word such as ``latest`` or ``recommended``.
ALIAS_PATTERN = r"^[a-z][a-z0-9-]{0,31}$"
AliasName = Annotated[str, Field(pattern=ALIAS_PATTERN, min_length=1, max_length=32)]

T = TypeVar("T")


class VersionStatus(StrEnum):
    """Life cycle of a version: a draft may be published or retracted, a published one retracted."""

    DRAFT = "draft"
    PUBLISHED = "published"
    RETRACTED = "retracted"


class MediumCreate(PhasecatModel):
    """Create or update a medium's descriptive record (``PUT /api/v1/media/{slug}``)."""

    schema_version: str = SCHEMA_VERSION
    name: str = Field(min_length=1, max_length=200)
    description: str | None = Field(default=None, max_length=10_000)
    tags: list[Tag] = Field(default_factory=list, max_length=50)
    coefficients: dict[Channel, ChannelCoefficients] = Field(
        default_factory=dict, description="σt, σs per channel when known, mm⁻¹"
    )
    conditions: MeasurementConditions | None = Field(
        default=None, description="the conditions its samples are measured in (dilution, temperature, …)"
    )


class ChannelSummary(PhasecatModel):
    """How many versions a channel holds and where its aliases point."""

    channel: Channel
    versions: int = Field(ge=0)
    aliases: dict[str, int] = Field(default_factory=dict, description="alias name → version number")


class MediumPublic(PhasecatModel):
    schema_version: str = SCHEMA_VERSION
    slug: Slug
    name: str
    description: str | None = None
    tags: list[str] = Field(default_factory=list)
    coefficients: dict[Channel, ChannelCoefficients] = Field(default_factory=dict)
    conditions: MeasurementConditions | None = Field(default=None, description="measurement conditions")
    campaigns: list[str] = Field(default_factory=list, description="campaigns of its measurements")
    rigs: list[str] = Field(default_factory=list, description="rigs of its measurements")
    channels: list[ChannelSummary] = Field(default_factory=list)
    created_at: datetime
    updated_at: datetime


class MeasurementPublic(PhasecatModel):
    """The measurement a version was extracted from."""

    schema_version: str = SCHEMA_VERSION
    id: int
    campaign: str | None = None
    rig_id: str | None = None
    frame_set_id: str | None = None
    frame_sha256: list[str] = Field(default_factory=list)
    calibration: dict[str, Any] | None = None
    calibration_sha256: str | None = None
    algorithm_version: str | None = None
    method: str | None = None
    parameters: dict[str, Any] = Field(default_factory=dict)
    quality_flags: list[QualityFlag] = Field(default_factory=list)
    diagnostics: list[dict[str, Any]] = Field(default_factory=list)
    result_key: str | None = None
    created_at: datetime


class ChannelVersion(PhasecatModel):
    """Which version of which medium's channel, and its life-cycle status (base of the version views)."""

    schema_version: str = SCHEMA_VERSION
    medium: Slug
    channel: Channel
    version: int = Field(ge=1)
    status: VersionStatus


class PhaseFunctionVersionSummary(ChannelVersion):
    """One version of one channel's phase function, without its table."""

    retracted_reason: str | None = None
    content_sha256: Sha256 = Field(description="hash of the table content (θ, p, σ, mask, fits, g)")
    g: FiniteFloat
    n_points: int = Field(ge=2)
    theta_measured: tuple[FiniteFloat, FiniteFloat] | None = Field(
        default=None, description="smallest and largest measured angle, rad"
    )
    parent_version: int | None = None
    aliases: list[str] = Field(default_factory=list)
    measurement_id: int | None = None
    method: str | None = Field(default=None, description="extraction method of the measurement behind it")
    quality_flags: list[QualityFlag] = Field(
        default_factory=list, description="the measurement's quality flags (severity info, warning or error)"
    )
    preview_image_url: str | None = Field(default=None, description="URL of the rendered preview PNG (the catalogue's …/versions/{n}/preview.png), when one exists")
    created_at: datetime
    published_at: datetime | None = None
    retracted_at: datetime | None = None


class PhaseFunctionVersionPublic(PhaseFunctionVersionSummary):
    """A version with its full table (θ, p, σ, measured mask, fits, provenance)."""

    table: PhaseFunctionTable
    measurement: MeasurementPublic | None = None


class MediumPhaseFunctions(PhasecatModel):
    """All channels of a medium at one version reference (``latest``, ``recommended`` or N)."""

    schema_version: str = SCHEMA_VERSION
    medium: Slug
    version: str
    channels: list[PhaseFunctionVersionPublic]


class PublishRequest(PhasecatModel):
    """Publish tables with their provenance (the alternative to posting an ``ExtractionResult``)."""

    schema_version: str = SCHEMA_VERSION
    kind: Literal["publish_request"] = "publish_request"
    tables: list[PhaseFunctionTable] = Field(min_length=1, max_length=3)
    provenance: Provenance | None = None
    campaign: str | None = Field(default=None, max_length=200)
    rig_id: str | None = Field(default=None, max_length=100)
    quality_flags: list[QualityFlag] = Field(default_factory=list)
    parent_version: dict[Channel, int] | None = Field(
        default=None, description="version each new one derives from; the current newest if absent"
    )
    parameters: dict[str, Any] | None = Field(
        default=None, description="the measurement's parameters when they are not the provenance's"
    )


class PublishedVersion(ChannelVersion):
    """What a publish did for one channel."""

    content_sha256: Sha256
    created: bool = Field(description="False when identical content already existed (nothing new written)")


class PublishResponse(PhasecatModel):
    schema_version: str = SCHEMA_VERSION
    items: list[PublishedVersion]


class RetractRequest(PhasecatModel):
    schema_version: str = SCHEMA_VERSION
    reason: str = Field(min_length=1, max_length=2000)


class AliasMove(PhasecatModel):
    """Point an alias at a version (``PUT …/aliases/{name}`` with ``If-Match``)."""

    schema_version: str = SCHEMA_VERSION
    version: int = Field(ge=1, le=2_147_483_647)


class AliasPublic(PhasecatModel):
    schema_version: str = SCHEMA_VERSION
    medium: Slug
    channel: Channel
    name: str
    version: int
    revision: int = Field(ge=1, description="bumped on every move; the ETag is derived from it")
    updated_at: datetime


class VersionDiff(PhasecatModel):
    """Per-angle comparison of two versions on the grid of ``to_version``.

    ``values_from`` is interpolated linearly in cosθ onto that grid;
    ``sigma`` = √(σ_from² + σ_to²) and ``z`` = difference / sigma where sigma > 0.
    """

    schema_version: str = SCHEMA_VERSION
    medium: Slug
    channel: Channel
    from_version: int
    to_version: int
    theta: list[float] = Field(description="rad")
    values_from: list[float] = Field(description="sr⁻¹")
    values_to: list[float] = Field(description="sr⁻¹")
    difference: list[float] = Field(description="to − from, sr⁻¹")
    sigma: list[float] | None = Field(default=None, description="combined standard deviation, sr⁻¹")
    z: list[float | None] | None = None
    measured_both: list[bool] = Field(description="True where both versions hold data, not model")
    max_abs_z: float | None = Field(default=None, description="over angles measured in both")
    rms_relative_difference: float = Field(
        description="rms of difference / values_to over angles measured in both"
    )
    g_from: float
    g_to: float


class Page(PhasecatModel, Generic[T]):
    """One page of a list; pass ``next_cursor`` back as ``cursor`` for the next one."""

    schema_version: str = SCHEMA_VERSION
    items: list[T]
    next_cursor: str | None = None
    limit: int


class Problem(PhasecatModel):
    """RFC 9457 problem details (``application/problem+json``)."""

    model_config = PhasecatModel.model_config | {"extra": "allow"}

    type: str = "about:blank"
    title: str
    status: int
    detail: str | None = None
    instance: str | None = None
    errors: list[dict[str, Any]] | None = None


__all__ = [
    "ALIAS_PATTERN",
    "TAG_PATTERN",
    "AliasMove",
    "AliasName",
    "AliasPublic",
    "ChannelSummary",
    "ChannelVersion",
    "MeasurementPublic",
    "MediumCreate",
    "MediumPhaseFunctions",
    "MediumPublic",
    "Page",
    "PhaseFunctionVersionPublic",
    "PhaseFunctionVersionSummary",
    "Problem",
    "PublishRequest",
    "PublishResponse",
    "PublishedVersion",
    "RetractRequest",
    "Tag",
    "VersionDiff",
    "VersionStatus",
]
