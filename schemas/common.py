"""Building blocks shared by every Phasecat message and record.

Every model is a pydantic v2 model that forbids unknown fields (a typo in a
message is an error, not a silently dropped value) and carries a
``schema_version`` so that consumers can refuse what they do not understand.
"""

from __future__ import annotations

import math
import re
from datetime import UTC, datetime
from enum import StrEnum
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

#: Bumped when any message changes incompatibly; minor additions keep it.
SCHEMA_VERSION = "1.0"

SHA256_PATTERN = r"^[0-9a-f]{64}$"
SLUG_PATTERN = r"^[a-z0-9](?:[a-z0-9-]{0,62}[a-z0-9])?$"
_SLUG_RE = re.compile(SLUG_PATTERN)


class Channel(StrEnum):
    """Colour channel of a measurement; a Bayer G1/G2 pair is merged into G."""

    R = "R"
    G = "G"
    B = "B"


#: The channel names in camera order, ``("R", "G", "B")``: the one tuple that schemas, pipelines
#: and services iterate over (derived from :class:`Channel`, so the two cannot drift apart).
CHANNELS: tuple[str, ...] = tuple(c.value for c in Channel)


class PhaseNormalization(StrEnum):
    """How a phase function is normalised over the sphere.

    ``unit_sphere``: ∫ p dω = 1 (sr⁻¹; renderers, Phasecat's convention).
    ``four_pi``: ∫ p dω = 4π (the paper's convention), p_four_pi = 4π · p_unit_sphere.
    """

    UNIT_SPHERE = "unit_sphere"
    FOUR_PI = "four_pi"


class PhasecatModel(BaseModel):
    """Base of all schemas: strict about unknown fields, finite floats only."""

    model_config = ConfigDict(extra="forbid", frozen=False, validate_assignment=True, ser_json_inf_nan="null")


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError(f"must be finite, got {value!r}")
    return value


FiniteFloat = Annotated[float, AfterValidator(_finite)]
NonNegativeFloat = Annotated[float, Field(ge=0.0), AfterValidator(_finite)]
PositiveFloat = Annotated[float, Field(gt=0.0), AfterValidator(_finite)]
Sha256 = Annotated[str, Field(pattern=SHA256_PATTERN, description="lower-case hex SHA-256 digest")]
Slug = Annotated[
    str,
    Field(
        pattern=SLUG_PATTERN,
        min_length=1,
        max_length=64,
        description="lower-case letters, digits and inner hyphens; never a path",
    ),
]


def utc_now() -> datetime:
    return datetime.now(UTC)


def check_finite_sequence(name: str, values: list[float]) -> list[float]:
    """Refuse NaN/Inf, naming the field, index and value."""
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise ValueError(f"{name}[{i}] must be finite, got {v!r}")
    return values


def is_slug(text: str) -> bool:
    return bool(_SLUG_RE.match(text))


class Provenance(PhasecatModel):
    """Where a result came from: enough to reproduce it."""

    schema_version: str = SCHEMA_VERSION
    source: str = Field(
        description="what produced it: 'extraction', 'simulation', 'synthetic-truth', 'import', 'model'"
    )
    algorithm_version: str | None = Field(default=None, description="version of the producing algorithm")
    method: str | None = Field(default=None, description="estimator or engine, e.g. 'inverse'")
    frame_sha256: list[Sha256] = Field(default_factory=list, description="input frames, content hashes")
    calibration_sha256: Sha256 | None = None
    parameters: dict[str, Any] = Field(default_factory=dict, description="options that change the result")
    campaign: str | None = None
    rig_id: str | None = None
    created_at: datetime = Field(default_factory=utc_now)
    notes: str | None = None
    reason: str | None = Field(default=None, description="why this result (or catalogue version) exists")
    conditions: dict[str, Any] | None = Field(
        default=None, description="measurement conditions: temperature_c, dilution, base, notes, camera")
    frames: list[dict[str, Any]] = Field(
        default_factory=list,
        description="each input frame: sha256, object_key, filename, rig_id, campaign, captured_at, exposure_time_s, role")
    parents: list[dict[str, Any]] = Field(
        default_factory=list,
        description="versions this one derives from: {channel, version, rig_id?, result_key?, role?}")
