"""Tabulated phase functions as exchanged between services and stored in the catalogue."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Self

from pydantic import Field, field_validator, model_validator

from .common import (
    SCHEMA_VERSION,
    Channel,
    FiniteFloat,
    PhasecatModel,
    PhaseNormalization,
    check_finite_sequence,
)
from .records import Provenance

if TYPE_CHECKING:
    import numpy as np

#: Relative tolerance on ∫p dω when a table claims to be normalised.  Tables are
#: stored as sampled values; the trapezoid rule in cosθ on a grid refined near the
#: forward peak is exact to ~1e-6, coarse grids are less precise, so we accept 1 %.
NORMALIZATION_RTOL = 1e-2


def sphere_integral(theta: np.ndarray, values: np.ndarray) -> float:
    """∫ p dω = 2π ∫ p(θ) sinθ dθ with the trapezoid rule in μ = cosθ (exact for p linear in μ)."""
    # lazy: NumPy costs ~0.15 s to import; reading a table from the catalogue does not need it
    import numpy as np

    mu = np.cos(theta)
    return float(2.0 * math.pi * np.sum(0.5 * (values[1:] + values[:-1]) * (mu[:-1] - mu[1:])))


def _sphere_integral_of(theta: Sequence[float], values: Sequence[float]) -> float:
    """:func:`sphere_integral` of a table's own lists, in plain Python (validating a table needs no NumPy)."""
    mu = [math.cos(t) for t in theta]
    return 2.0 * math.pi * math.fsum(
        0.5 * (values[i + 1] + values[i]) * (mu[i] - mu[i + 1]) for i in range(len(mu) - 1)
    )


class PhaseFit(PhasecatModel):
    """A parametric model fitted to (part of) a table."""

    schema_version: str = SCHEMA_VERSION
    model: str = Field(description="'hg' or '2hg'")
    params: dict[str, FiniteFloat] = Field(description="hg: {g}; 2hg: {weight, g1, g2}")
    theta_range: tuple[FiniteFloat, FiniteFloat] = Field(description="fitted range, radians")
    residual_rms_log: FiniteFloat = Field(ge=0, description="rms of ln(p_data/p_model) over the fitted range")
    n_points: int = Field(ge=0)


class PhaseFunctionTable(PhasecatModel):
    """p(θ) on a θ grid for one colour channel.

    ``values`` are in sr⁻¹ with ∫ p dω = 1 (``normalization='unit_sphere'``); a
    table in the paper's convention (∫ p dω = 4π) says ``four_pi``.  ``sigma`` is
    the per-sample standard deviation (same unit); ``measured[i]`` is False where
    the value is an extrapolation by the fitted model, not data.
    """

    schema_version: str = SCHEMA_VERSION
    channel: Channel
    theta: list[float] = Field(min_length=2, description="scattering angles, radians, strictly increasing in [0, π]")
    values: list[float] = Field(min_length=2, description="p(θ), sr⁻¹")
    sigma: list[float] | None = Field(default=None, description="standard deviation of each value, sr⁻¹")
    measured: list[bool] | None = Field(default=None, description="True where the value is data, not model")
    normalization: PhaseNormalization = PhaseNormalization.UNIT_SPHERE
    g: FiniteFloat = Field(ge=-1, le=1, description="mean cosine ∫ cosθ p dω / ∫ p dω")
    level_rel_sigma: FiniteFloat | None = Field(
        default=None, ge=0,
        description="relative 1σ of the level of p, common to every measured angle (its normalisation); "
        "already part of sigma",
    )
    fits: list[PhaseFit] = Field(default_factory=list)
    provenance: Provenance | None = None

    @field_validator("theta")
    @classmethod
    def _theta_grid(cls, theta: list[float]) -> list[float]:
        check_finite_sequence("theta", theta)
        for i, t in enumerate(theta):
            if t < 0.0 or t > math.pi + 1e-12:
                raise ValueError(f"theta[{i}] = {t!r} is outside [0, π] (radians)")
        for i in range(1, len(theta)):
            if not theta[i] > theta[i - 1]:
                raise ValueError(
                    f"theta must be strictly increasing: theta[{i - 1}] = {theta[i - 1]!r}, theta[{i}] = {theta[i]!r}"
                )
        return theta

    @field_validator("values")
    @classmethod
    def _values(cls, values: list[float]) -> list[float]:
        check_finite_sequence("values", values)
        for i, v in enumerate(values):
            if v < 0.0:
                raise ValueError(f"values[{i}] = {v!r} is negative; a phase function is ≥ 0")
        if not any(v > 0 for v in values):
            raise ValueError("values are all zero; a phase function must have positive mass")
        return values

    @field_validator("sigma")
    @classmethod
    def _sigma(cls, sigma: list[float] | None) -> list[float] | None:
        if sigma is None:
            return None
        check_finite_sequence("sigma", sigma)
        for i, s in enumerate(sigma):
            if s < 0.0:
                raise ValueError(f"sigma[{i}] = {s!r} is negative; a standard deviation is ≥ 0")
        return sigma

    @model_validator(mode="after")
    def _lengths_and_norm(self) -> Self:
        n = len(self.theta)
        for name in ("values", "sigma", "measured"):
            seq = getattr(self, name)
            if seq is not None and len(seq) != n:
                raise ValueError(f"{name} has {len(seq)} samples but theta has {n}")
        expected = 1.0 if self.normalization == PhaseNormalization.UNIT_SPHERE else 4.0 * math.pi
        # Only a table spanning the whole sphere can be checked against its normalisation.
        if self.theta[0] <= 1e-9 and self.theta[-1] >= math.pi - 1e-9:
            total = _sphere_integral_of(self.theta, self.values)
            if abs(total / expected - 1.0) > NORMALIZATION_RTOL:
                raise ValueError(
                    f"values integrate to {total:.6g} over the sphere, expected {expected:.6g} "
                    f"for normalization={self.normalization.value!r}"
                )
        return self

    # Convenience accessors (not serialised).
    def theta_array(self) -> np.ndarray:
        # lazy: NumPy only for the callers that compute on the table
        import numpy as np

        return np.asarray(self.theta, dtype=np.float64)

    def values_array(self) -> np.ndarray:
        # lazy: NumPy only for the callers that compute on the table
        import numpy as np

        return np.asarray(self.values, dtype=np.float64)

    def to_unit_sphere(self) -> PhaseFunctionTable:
        """The same table with ∫p dω = 1."""
        if self.normalization == PhaseNormalization.UNIT_SPHERE:
            return self
        scale = 1.0 / (4.0 * math.pi)
        return self.model_copy(
            update={
                "values": [v * scale for v in self.values],
                "sigma": None if self.sigma is None else [s * scale for s in self.sigma],
                "normalization": PhaseNormalization.UNIT_SPHERE,
            }
        )
