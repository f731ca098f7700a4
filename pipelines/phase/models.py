"""The phase-function models other than Mie: the :class:`PhaseModel` protocol, Henyey–Greenstein,
two-lobe HG and the tabulated phase function.

Every model follows :class:`PhaseModel`: ``pdf(theta)``, ``pdf_mu(mu)``, ``mean_cosine()``,
``sampling_table(n)`` (μ = F⁻¹(u) at u = linspace(0, 1, n), increasing, in [−1, 1]),
``to_table(theta)``, ``spec()`` (a string that :func:`~phasecat.pipelines.phase.parse_phase_spec`
turns back into an equal model) and the attribute ``name``.  The concrete models also offer
``cap_mass(x)``, the exact probability that 1 − μ < x (the CDF behind their sampling tables, handy
for χ² tests).  Values in sr⁻¹ with ∫ p dω = 1, angles in radians.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from .._validation import finite_number
from ._base import (
    DEFAULT_GRID_N,
    DEFAULT_SAMPLING_N,
    FOUR_PI,
    TWO_PI,
    FloatArray,
    _angles_xy,
    _check_g,
    _check_n,
    _fmt,
    _Frozen,
    _invert_cap_mass,
    _monotone_mu,
    _mu_xy,
)
from .grids import grid_for, phase_grid

# --------------------------------------------------------------------------------------------
# protocol
# --------------------------------------------------------------------------------------------


@runtime_checkable
class PhaseModel(Protocol):
    """What every phase-function model offers (all values in sr⁻¹, ∫ p dω = 1)."""

    @property
    def name(self) -> str: ...  # "hg", "2hg", "table", "mie"

    def pdf(self, theta: ArrayLike) -> FloatArray: ...

    def pdf_mu(self, mu: ArrayLike) -> FloatArray: ...

    def mean_cosine(self) -> float: ...

    def sampling_table(self, n: int = DEFAULT_SAMPLING_N) -> FloatArray: ...

    def to_table(self, theta: ArrayLike | None = None) -> TabulatedPhase: ...

    def spec(self) -> str: ...


class _ModelMethods:
    """``to_table`` and ``sampling_table`` shared by the models; each needs ``pdf`` and ``cap_mass``
    (the exact distribution P(1 − μ < x)), and a model with a closed form overrides them."""

    def to_table(self, theta: ArrayLike | None = None) -> TabulatedPhase:
        th = grid_for(self) if theta is None else np.asarray(theta, dtype=np.float64)  # type: ignore[arg-type]
        return TabulatedPhase(th, self.pdf(th))  # type: ignore[attr-defined]

    def sampling_table(self, n: int = DEFAULT_SAMPLING_N) -> FloatArray:
        return _invert_cap_mass(self.cap_mass, _check_n(n))  # type: ignore[attr-defined]


# --------------------------------------------------------------------------------------------
# Henyey–Greenstein and two-lobe HG
# --------------------------------------------------------------------------------------------


def _hg_pdf_xy(g: float, x: FloatArray, y: FloatArray) -> FloatArray:
    # 1 + g² − 2gμ written so that no digits cancel at the peak (x → 0 for g > 0, y → 0 for g < 0)
    if g >= 0.0:
        d = (1.0 - g) ** 2 + 2.0 * g * x
    else:
        d = (1.0 + g) ** 2 - 2.0 * g * y
    return np.asarray((1.0 - g * g) / (FOUR_PI * d * np.sqrt(d)), dtype=np.float64)


def _hg_cap_mass(g: float, x: FloatArray) -> FloatArray:
    """P(1 − μ < x) for HG(g): (1+g)·x / (a (a + 1 − g)), a = √((1−g)² + 2gx); exact at g = 0."""
    a = np.sqrt(np.maximum((1.0 - g) ** 2 + 2.0 * g * x, 0.0))
    den = a * (a + 1.0 - g)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(den > 0, (1.0 + g) * x / np.where(den > 0, den, 1.0), 1.0)
    return np.asarray(np.clip(out, 0.0, 1.0), dtype=np.float64)


@dataclass(frozen=True)
class HenyeyGreenstein(_ModelMethods):
    """p(μ) = (1 − g²) / (4π (1 + g² − 2gμ)^{3/2}), sr⁻¹; |g| < 1."""

    g: float
    name: str = field(default="hg", init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "g", _check_g("g", self.g))

    def pdf(self, theta: ArrayLike) -> FloatArray:
        return _hg_pdf_xy(self.g, *_angles_xy(theta))

    def pdf_mu(self, mu: ArrayLike) -> FloatArray:
        return _hg_pdf_xy(self.g, *_mu_xy(mu))

    def mean_cosine(self) -> float:
        return self.g

    def cap_mass(self, x: ArrayLike) -> FloatArray:
        """Probability that 1 − μ < x (x in [0, 2])."""
        return _hg_cap_mass(self.g, np.asarray(x, dtype=np.float64))

    def sampling_table(self, n: int = DEFAULT_SAMPLING_N) -> FloatArray:
        n = _check_n(n)
        g = self.g
        v = np.linspace(-1.0, 1.0, n)  # v = 2u − 1
        # closed-form inverse CDF, rearranged so that g → 0 gives μ = v without cancellation
        num = v + 0.5 * g * (3.0 + v * v + 2.0 * g * v + g * g * (v * v - 1.0))
        mu = num / (1.0 + g * v) ** 2
        mu[0], mu[-1] = -1.0, 1.0
        return _monotone_mu(mu)

    def theta_grid(self, n: int = DEFAULT_GRID_N) -> FloatArray:
        """θ grid (rad) refined at this lobe's forward peak (:func:`phase_grid`)."""
        return phase_grid(self.g, n)

    def spec(self) -> str:
        return f"hg:{_fmt(self.g)}"


@dataclass(frozen=True)
class TwoLobeHG(_ModelMethods):
    """p = w·HG(g1) + (1 − w)·HG(g2), 0 ≤ w ≤ 1 (g2 < 0 gives a backward lobe)."""

    weight: float
    g1: float
    g2: float
    name: str = field(default="2hg", init=False)

    def __post_init__(self) -> None:
        w = finite_number("weight", self.weight)
        if not 0.0 <= w <= 1.0:
            raise ValueError(f"weight = {self.weight!r} must lie in [0, 1]")
        object.__setattr__(self, "weight", w)
        object.__setattr__(self, "g1", _check_g("g1", self.g1))
        object.__setattr__(self, "g2", _check_g("g2", self.g2))

    def _pdf_xy(self, x: FloatArray, y: FloatArray) -> FloatArray:
        w = self.weight
        return w * _hg_pdf_xy(self.g1, x, y) + (1.0 - w) * _hg_pdf_xy(self.g2, x, y)

    def pdf(self, theta: ArrayLike) -> FloatArray:
        return self._pdf_xy(*_angles_xy(theta))

    def pdf_mu(self, mu: ArrayLike) -> FloatArray:
        return self._pdf_xy(*_mu_xy(mu))

    def mean_cosine(self) -> float:
        return self.weight * self.g1 + (1.0 - self.weight) * self.g2

    def cap_mass(self, x: ArrayLike) -> FloatArray:
        xa = np.asarray(x, dtype=np.float64)
        w = self.weight
        return w * _hg_cap_mass(self.g1, xa) + (1.0 - w) * _hg_cap_mass(self.g2, xa)

    def theta_grid(self, n: int = DEFAULT_GRID_N) -> FloatArray:
        """θ grid (rad) refined at both lobes, each by its weight (a lobe of weight 0 is left out)."""
        lobes = [(gv, w) for gv, w in ((self.g1, self.weight), (self.g2, 1.0 - self.weight)) if w > 0]
        return phase_grid([gv for gv, _ in lobes], n, lobe_weights=[w for _, w in lobes])

    def spec(self) -> str:
        return f"2hg:{_fmt(self.weight)},{_fmt(self.g1)},{_fmt(self.g2)}"


# --------------------------------------------------------------------------------------------
# tabulated phase function
# --------------------------------------------------------------------------------------------


def _phi1(z: FloatArray) -> FloatArray:
    """(e^z − 1)/z, exact near 0."""
    small = np.abs(z) < 1e-8
    zz = np.where(small, 1.0, z)
    return np.where(small, 1.0 + 0.5 * z, np.expm1(zz) / zz)


def _phi2(z: FloatArray) -> FloatArray:
    """∫₀¹ t e^{zt} dt = (e^z (z − 1) + 1)/z², by its series where the closed form cancels."""
    small = np.abs(z) < 1.0
    zs = np.where(small, z, 0.0)
    # Σ z^k / (k! (k+2)), Horner with k! folded in
    acc = np.zeros_like(zs)
    for k in range(24, -1, -1):
        acc = acc * zs / (k + 1) + 1.0 / (k + 2)
    zl = np.where(small, 1.0, z)
    with np.errstate(over="ignore", invalid="ignore"):
        closed = (np.exp(np.minimum(zl, 700.0)) * (zl - 1.0) + 1.0) / (zl * zl)
    return np.where(small, acc, closed)


class TabulatedPhase(_Frozen):
    """A phase function given on θ nodes, interpolated in μ = cosθ and normalised exactly.

    Interpolation: between neighbouring nodes p is log-linear in μ (an exponential in μ) when both
    values are positive, linear in μ when either is zero.  HG-like peaks are nearly exponential in
    μ on a grid refined near the peak, so this keeps tables with 1e6 … 1e10 dynamic range accurate,
    and every integral of the interpolant (mass, mean cosine, CDF and its inverse) is closed-form.
    Outside the tabulated θ range p is held constant at the end values.  The stored values are
    rescaled so that the interpolant integrates to exactly 1 over the sphere;
    ``normalization_factor`` is ∫ p dω of the values as given.

    ``theta``: radians, strictly increasing within [0, π]; ``values``: finite, ≥ 0, not all zero
    (any scale: a table in the paper's 4π convention is fine).
    """

    name = "table"

    def __init__(self, theta: ArrayLike, values: ArrayLike, *, source: str | None = None) -> None:
        th = np.array(theta, dtype=np.float64).ravel()
        v = np.array(values, dtype=np.float64).ravel()
        if th.size < 2:
            raise ValueError(f"theta has {th.size} samples; a table needs at least 2")
        if v.size != th.size:
            raise ValueError(f"values has {v.size} samples but theta has {th.size}")
        for nm, arr in (("theta", th), ("values", v)):
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                raise ValueError(f"{nm}[{bad[0]}] = {arr[bad[0]]!r} is not finite")
        bad = np.flatnonzero((th < -1e-12) | (th > math.pi + 1e-12))
        if bad.size:
            raise ValueError(f"theta[{bad[0]}] = {th[bad[0]]!r} is outside [0, π] (radians)")
        th = np.clip(th, 0.0, math.pi)
        bad = np.flatnonzero(np.diff(th) <= 0)
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"theta must be strictly increasing: theta[{i}] = {th[i]!r}, theta[{i + 1}] = {th[i + 1]!r}"
            )
        bad = np.flatnonzero(v < 0)
        if bad.size:
            raise ValueError(f"values[{bad[0]}] = {v[bad[0]]!r} is negative; a phase function is ≥ 0")
        if not np.any(v > 0):
            raise ValueError("values are all zero; a phase function must have positive mass")
        self.theta: FloatArray = th
        self.source = source
        x, _ = _angles_xy(th)
        vv = v.copy()
        # hold the end values constant out to θ = 0 and θ = π
        if th[0] > 0.0:
            x = np.concatenate([[0.0], x])
            vv = np.concatenate([[vv[0]], vv])
        if th[-1] < math.pi:
            x = np.concatenate([x, [2.0]])
            vv = np.concatenate([vv, [vv[-1]]])
        mass0, _, _ = self._segments(x, vv)
        total = TWO_PI * float(mass0.sum())
        self.normalization_factor: float = total
        if abs(total - 1.0) <= 8 * np.finfo(float).eps:
            total = 1.0  # already normalised: keep the values bit-exact (specs round-trip)
        self._x = x
        self._p = vv / total
        self._mass, self._first, self._z = self._segments(self._x, self._p)
        self._cum = np.concatenate([[0.0], np.cumsum(TWO_PI * self._mass)])
        self.values: FloatArray = v / total
        for arr in (self.theta, self.values, self._x, self._p, self._mass, self._first, self._z, self._cum):
            arr.setflags(write=False)
        self._freeze()

    @staticmethod
    def _segments(x: FloatArray, p: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Per segment: ∫ p dx, ∫ (x − x_a) p dx and the log slope z = ln(p_b/p_a) (NaN: linear)."""
        dx = np.diff(x)
        pa, pb = p[:-1], p[1:]
        logseg = (pa > 0) & (pb > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(logseg, np.log(np.where(logseg, pb, 1.0) / np.where(logseg, pa, 1.0)), np.nan)
        zz = np.where(logseg, z, 0.0)
        mass = np.where(logseg, pa * dx * _phi1(zz), 0.5 * dx * (pa + pb))
        first = np.where(logseg, pa * dx * dx * _phi2(zz), dx * dx * (pa / 6.0 + pb / 3.0))
        return mass, first, z

    # -- evaluation ---------------------------------------------------------------------------
    def _pdf_x(self, x: FloatArray) -> FloatArray:
        xs, ps, z = self._x, self._p, self._z
        k = np.clip(np.searchsorted(xs, x, side="right") - 1, 0, xs.size - 2)
        dx = xs[k + 1] - xs[k]
        t = np.clip((x - xs[k]) / dx, 0.0, 1.0)
        zk = z[k]
        lin = np.isnan(zk)
        pa, pb = ps[k], ps[k + 1]
        with np.errstate(divide="ignore"):
            logv = np.exp(np.log(np.where(lin, 1.0, pa)) + np.where(lin, 0.0, zk) * t)
        return np.asarray(np.where(lin, pa + (pb - pa) * t, logv), dtype=np.float64)

    def pdf(self, theta: ArrayLike) -> FloatArray:
        x, _ = _angles_xy(theta)
        return self._pdf_x(x)

    def pdf_mu(self, mu: ArrayLike) -> FloatArray:
        x, _ = _mu_xy(mu)
        return self._pdf_x(x)

    def mean_cosine(self) -> float:
        # g = 1 − ∫ x p dω, accurate for g → 1
        return 1.0 - TWO_PI * float(np.sum(self._x[:-1] * self._mass + self._first))

    def cap_mass(self, x: ArrayLike) -> FloatArray:
        """Probability that 1 − μ < x: the exact CDF of the interpolant, in x."""
        xa = np.clip(np.asarray(x, dtype=np.float64), 0.0, 2.0)
        xs, ps, z = self._x, self._p, self._z
        k = np.clip(np.searchsorted(xs, xa, side="right") - 1, 0, xs.size - 2)
        s = xa - xs[k]
        dx = xs[k + 1] - xs[k]
        zk = z[k]
        lin = np.isnan(zk)
        pa, pb = ps[k], ps[k + 1]
        zt = np.where(lin, 0.0, zk) * s / dx
        part = np.where(lin, pa * s + 0.5 * (pb - pa) * s * s / dx, pa * s * _phi1(zt))
        return np.asarray(np.clip(self._cum[k] + TWO_PI * part, 0.0, 1.0), dtype=np.float64)

    def sampling_table(self, n: int = DEFAULT_SAMPLING_N) -> FloatArray:
        """Exact inverse of the interpolant's CDF in μ at u = linspace(0, 1, n)."""
        n = _check_n(n)
        u = np.linspace(0.0, 1.0, n)
        target = 1.0 - u  # forward-cap mass
        cum = self._cum
        nseg = self._mass.size
        k = np.clip(np.searchsorted(cum, target, side="left") - 1, 0, nseg - 1)
        rem = np.maximum(target - cum[k], 0.0) / TWO_PI
        xs, ps, z = self._x, self._p, self._z
        dx = xs[k + 1] - xs[k]
        pa, pb = ps[k], ps[k + 1]
        zk = z[k]
        lin = np.isnan(zk)
        # log-linear segment: s = (Δ/z) log1p(z R / (p_a Δ)), written as (R/p_a)·log1p(q)/q
        with np.errstate(divide="ignore", invalid="ignore"):
            q = np.where(lin, 0.0, zk) * rem / np.where(pa > 0, pa * dx, 1.0)
            q = np.maximum(q, -1.0 + 1e-300)
            ratio = np.where(np.abs(q) < 1e-12, 1.0 - 0.5 * q, np.log1p(q) / np.where(q == 0, 1.0, q))
            s_log = rem / np.where(pa > 0, pa, 1.0) * ratio
            # linear segment: p_a s + m s²/2 = R, solved without cancellation
            m = (pb - pa) / dx
            disc = np.sqrt(np.maximum(pa * pa + 2.0 * m * rem, 0.0))
            den = pa + disc
            s_lin = np.where(den > 0, 2.0 * rem / np.where(den > 0, den, 1.0), 0.0)
        s = np.clip(np.where(lin, s_lin, s_log), 0.0, dx)
        x = xs[k] + s
        x[0] = 2.0
        x[-1] = 0.0
        return _monotone_mu(1.0 - x)

    def to_table(self, theta: ArrayLike | None = None) -> TabulatedPhase:
        if theta is None:
            return self
        th = np.asarray(theta, dtype=np.float64)
        return TabulatedPhase(th, self.pdf(th))

    def theta_grid(self, n: int = DEFAULT_GRID_N) -> FloatArray:
        """The table's own nodes (rad); ``n`` is ignored."""
        return np.asarray(self.theta)

    def spec(self) -> str:
        if self.source is not None:
            return f"table:{self.source}"
        return "table:" + json.dumps({"theta": self.theta.tolist(), "values": self.values.tolist()})

    def __repr__(self) -> str:
        src = f", source={self.source!r}" if self.source else ""
        return f"TabulatedPhase(n={self.theta.size}, g={self.mean_cosine():.6g}{src})"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TabulatedPhase):
            return NotImplemented
        return bool(np.array_equal(self.theta, other.theta) and np.array_equal(self.values, other.values))

    def __hash__(self) -> int:
        return hash((self.theta.tobytes(), self.values.tobytes()))

    @classmethod
    def from_record(cls, record: Any, *, source: str | None = None) -> TabulatedPhase:
        """From a ``schemas.PhaseFunctionTable`` or any mapping with ``theta`` and ``values``."""
        if isinstance(record, Mapping):
            data = record
        elif hasattr(record, "theta") and hasattr(record, "values"):
            data = {"theta": record.theta, "values": record.values}
        else:
            raise ValueError(f"record of type {type(record).__name__} has no 'theta' and 'values'")
        for key in ("theta", "values"):
            if key not in data:
                raise ValueError(f"phase table is missing the key {key!r} (has {sorted(data)})")
        return cls(data["theta"], data["values"], source=source)
