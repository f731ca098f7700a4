"""Phase-function models: Henyey–Greenstein, two-lobe HG, tabulated, Mie; grids, specs and fits.

Conventions (docs/physics.md §1): angles θ in radians, μ = cosθ, p(θ) in sr⁻¹ with ∫ p dω = 1 over the
unit sphere (the paper's 4π convention is p_paper = 4π·p).

Every model follows the :class:`PhaseModel` protocol: ``pdf(theta)``, ``pdf_mu(mu)``,
``mean_cosine()``, ``sampling_table(n)`` (μ = F⁻¹(u) at u = linspace(0, 1, n), increasing, in
[−1, 1]), ``to_table(theta)``, ``spec()`` (a string that :func:`parse_phase_spec` turns back into an
equal model) and the attribute ``name``.  All four concrete models also offer ``cap_mass(x)``, the
exact probability that 1 − μ < x (the CDF behind their sampling tables, handy for χ² tests).

Also here: :func:`phase_grid` / :func:`grid_for` (θ grids refined at the peak), :func:`mie_rgb` and
:meth:`MiePhase.for_channel` (one Mie model per camera channel), and the log-space fits
:func:`fit_hg`, :func:`fit_two_lobe_hg`, :func:`fit_best` returning :class:`PhaseFit`.

Numerics.  Forward peaks with g up to 0.999 have a width of ~(1−g)²/(2g) ≈ 5e-7 in 1 − μ, so
everything near the peak is computed in x = 1 − μ = 2 sin²(θ/2) (and y = 1 + μ = 2 cos²(θ/2) near
the backward direction), never as 1 − cosθ, which would lose all digits there.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from numpy.polynomial import legendre as _leg
from numpy.typing import ArrayLike, NDArray

from ._validation import finite_number

if TYPE_CHECKING:  # pragma: no cover
    from phasecat.schemas.phase import PhaseFit as PhaseFitRecord

__all__ = [
    "CHANNEL_WAVELENGTHS_NM",
    "DEFAULT_GRID_N",
    "HenyeyGreenstein",
    "MiePhase",
    "PhaseFit",
    "PhaseModel",
    "TabulatedPhase",
    "TwoLobeHG",
    "fit_best",
    "fit_hg",
    "fit_two_lobe_hg",
    "grid_for",
    "mie_rgb",
    "parse_phase_spec",
    "phase_grid",
]

FloatArray = NDArray[np.float64]

FOUR_PI = 4.0 * math.pi
TWO_PI = 2.0 * math.pi

#: Default number of θ samples of :func:`phase_grid`; with it the trapezoid rule in μ and the
#: exact integral of the :class:`TabulatedPhase` interpolant of HG(g) are within 1e-6 of 1 for
#: |g| ≤ 0.999 (see tests/test_phase.py and ``python -m bench.accuracy_report``).
DEFAULT_GRID_N = 8193

#: Default number of entries of a sampling table (inverse CDF in μ).
DEFAULT_SAMPLING_N = 4097

#: Representative vacuum wavelengths of the camera channels, nm (used for per-channel Mie models).
CHANNEL_WAVELENGTHS_NM: dict[str, float] = {"R": 600.0, "G": 540.0, "B": 460.0}

#: Step in size parameter of the polydisperse Mie average, and the largest size parameter.
_MIE_X_STEP = 0.15
_MIE_X_MAX = 3000.0

#: Largest |g| accepted by the fits (the models accept anything with |g| < 1).
_FIT_G_MAX = 0.9999


# --------------------------------------------------------------------------------------------
# protocol and small helpers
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


def _check_g(name: str, value: Any) -> float:
    g = finite_number(name, value)
    if not abs(g) < 1.0:
        raise ValueError(f"{name} = {value!r}: an HG asymmetry must satisfy |g| < 1")
    return g


def _angles_xy(theta: ArrayLike, name: str = "theta") -> tuple[FloatArray, FloatArray]:
    """θ (radians, any real value) → (x, y) = (1 − cosθ, 1 + cosθ) without cancellation."""
    t = np.asarray(theta, dtype=np.float64)
    if not np.all(np.isfinite(t)):
        bad = t[~np.isfinite(t)].ravel()[0]
        raise ValueError(f"{name} contains a non-finite value ({bad!r})")
    s = np.sin(0.5 * t)
    c = np.cos(0.5 * t)
    return 2.0 * s * s, 2.0 * c * c


def _mu_xy(mu: ArrayLike, name: str = "mu") -> tuple[FloatArray, FloatArray]:
    m = np.asarray(mu, dtype=np.float64)
    if not np.all(np.isfinite(m)):
        bad = m[~np.isfinite(m)].ravel()[0]
        raise ValueError(f"{name} contains a non-finite value ({bad!r})")
    if m.size and (m.min() < -1.0 - 1e-12 or m.max() > 1.0 + 1e-12):
        bad = m[(m < -1.0 - 1e-12) | (m > 1.0 + 1e-12)].ravel()[0]
        raise ValueError(f"{name} = {bad!r} is outside [-1, 1]")
    m = np.clip(m, -1.0, 1.0)
    return 1.0 - m, 1.0 + m


def _check_n(n: Any, name: str = "n", minimum: int = 2) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or int(n) < minimum:
        raise ValueError(f"{name} = {n!r} must be an integer ≥ {minimum}")
    return int(n)


def _fmt(v: float) -> str:
    """Shortest float text that round-trips exactly."""
    return repr(float(v))


def _monotone_mu(mu: FloatArray) -> FloatArray:
    mu = np.clip(mu, -1.0, 1.0)
    return np.maximum.accumulate(mu)


def _invert_cap_mass(cap_mass: Any, n: int, iterations: int = 64) -> FloatArray:
    """Sampling table from the forward-cap mass G(x) = P(1 − μ < x) (increasing on [0, 2]).

    Vectorised bisection in x: u = P(μ' ≤ μ) = 1 − G(1 − μ).  64 halvings of [0, 2] reach
    below 1e-19, i.e. full relative precision even for peaks of width 5e-7 in x.
    """
    u = np.linspace(0.0, 1.0, n)
    target = 1.0 - u
    lo = np.zeros(n)
    hi = np.full(n, 2.0)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        below = cap_mass(mid) < target
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    x = 0.5 * (lo + hi)
    x[0] = 2.0  # u = 0 is μ = −1 whatever the density does there
    x[-1] = 0.0
    return _monotone_mu(1.0 - x)


class _Frozen:
    """Immutable after ``__init__`` (models are shared between channels, threads and caches)."""

    _frozen = False

    def __setattr__(self, key: str, value: Any) -> None:
        if self._frozen:
            raise AttributeError(f"{type(self).__name__} is immutable (cannot set {key!r})")
        object.__setattr__(self, key, value)

    def _freeze(self) -> None:
        object.__setattr__(self, "_frozen", True)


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


# --------------------------------------------------------------------------------------------
# Mie
# --------------------------------------------------------------------------------------------


def _parse_m(value: Any) -> complex:
    try:
        m = complex(value)
    except (TypeError, ValueError):
        raise ValueError(f"m_rel = {value!r} is not a (complex) number") from None
    if not (math.isfinite(m.real) and math.isfinite(m.imag)) or m.real <= 0:
        raise ValueError(f"m_rel = {value!r} must be finite with a positive real part")
    # miepython's convention is m = n − ik with k ≥ 0 for absorption
    return complex(m.real, -abs(m.imag))


class MiePhase(_ModelMethods, _Frozen):
    """Mie phase function of spheres in a medium (miepython), optionally a log-normal polydispersion.

    ``m_rel``: particle index / medium index (complex allowed, absorption as ±ik);
    ``wavelength_nm``: vacuum wavelength; ``diameter_um``: sphere diameter (the median of the
    number distribution when ``sigma_ln`` is given); ``n_medium``: index of the liquid (sets the
    wavelength inside it: size parameter x = π d n_medium / λ); ``sigma_ln``: standard deviation of
    ln d of a log-normal number distribution (None or 0: monodisperse); ``n_sizes``: the least
    number of sizes in the size average (more are used when the distribution is wide, see below);
    ``x_step``: the size-parameter step of that average.

    Amplitudes: S1, S2 from miepython's Mie coefficients (``an_bn``), summed over orders with the
    angular functions π_n, τ_n on Gauss–Legendre nodes in μ; the unpolarised intensity
    (|S1|² + |S2|²)/2 is ∝ C_sca·p_d, so the polydisperse phase function is the number-weighted
    sum of intensities, normalised at the end.  The size average is a trapezoid rule on a uniform
    grid in x (step ≤ 0.15, ±6σ, trimmed where the scattering weight is < 1e-12): p_d(θ) ripples in
    x with periods ≳ 1.4, which a Gauss–Hermite rule in ln d does not resolve.  Accuracy of the
    default step against a 7× finer one: 3e-8 for d = 1 µm, σ = 0.3; for d ≳ 5 µm narrow
    resonances make the backward hemisphere converge slowly (~1 % at 150°, 0.4 % below 90°).  The mixture is a
    polynomial in μ (degree 2N for N Mie terms), stored as its exact Legendre expansion
    p(μ) = Σ (2l+1)/(4π) χ_l P_l(μ): evaluation is fast (Clenshaw), normalisation exact (χ_0 = 1)
    and g = χ_1.
    """

    name = "mie"

    def __init__(
        self,
        m_rel: complex | float,
        wavelength_nm: float,
        diameter_um: float,
        *,
        n_medium: float = 1.33,
        sigma_ln: float | None = None,
        n_sizes: int = 32,
        x_step: float = _MIE_X_STEP,
    ) -> None:
        self.m_rel = _parse_m(m_rel)
        self.wavelength_nm = finite_number("wavelength_nm", wavelength_nm)
        self.diameter_um = finite_number("diameter_um", diameter_um)
        self.n_medium = finite_number("n_medium", n_medium)
        for nm, val in (("wavelength_nm", self.wavelength_nm), ("diameter_um", self.diameter_um),
                        ("n_medium", self.n_medium)):
            if val <= 0:
                raise ValueError(f"{nm} = {val!r} must be > 0")
        sig = None if sigma_ln is None else finite_number("sigma_ln", sigma_ln)
        if sig is not None and sig < 0:
            raise ValueError(f"sigma_ln = {sigma_ln!r} must be ≥ 0")
        self.sigma_ln = sig if sig else None
        self.n_sizes = _check_n(n_sizes, "n_sizes", 1)
        self.x_step = finite_number("x_step", x_step)
        if not 0 < self.x_step <= 1.0:
            raise ValueError(f"x_step = {x_step!r} must lie in (0, 1] (size-parameter step of the size average)")
        self._coef, self._g, self.size_parameter = self._expand()
        self._cdf_coef = _leg.legint(self._coef, lbnd=-1.0) * TWO_PI
        self._coef.setflags(write=False)
        self._cdf_coef.setflags(write=False)
        self._freeze()

    def _expand(self) -> tuple[FloatArray, float, float]:
        import miepython

        x0 = math.pi * self.diameter_um * 1e3 * self.n_medium / self.wavelength_nm
        if self.sigma_ln is None:
            xs, wq = np.array([x0]), np.array([1.0])
        else:
            sig = self.sigma_ln
            # scattering weight of ln x ∝ Gaussian · x² (geometric cross-section; Q_sca ≤ ~4)
            probe = np.linspace(-6.0, 6.0, 2401)
            keep = np.flatnonzero(-0.5 * probe**2 + 2.0 * sig * probe >= math.log(1e-12) + np.max(
                -0.5 * probe**2 + 2.0 * sig * probe))
            lo, hi = x0 * math.exp(sig * probe[keep[0]]), x0 * math.exp(sig * probe[keep[-1]])
            n = max(self.n_sizes, int(math.ceil((hi - lo) / self.x_step)) + 1)
            xs = np.linspace(lo, hi, n)
            wq = np.exp(-0.5 * (np.log(xs / x0) / sig) ** 2) / xs  # log-normal number density in x
            wq[[0, -1]] *= 0.5
        if xs.max() > _MIE_X_MAX:
            raise ValueError(
                f"size parameter {xs.max():.0f} (diameter_um = {self.diameter_um!r}) exceeds {_MIE_X_MAX}: "
                "too many Mie terms for the Legendre expansion; tabulate the phase function instead"
            )
        coeffs = [miepython.an_bn(self.m_rel, float(x)) for x in xs]
        n_max = max(len(a) for a, _ in coeffs)
        lmax = 2 * n_max
        from scipy.special import roots_legendre  # O(n) nodes; numpy's leggauss is O(n³)

        mu, w = roots_legendre(lmax + 8)  # exact for the moments: integrand degree ≤ 4 n_max
        order = np.arange(1, n_max + 1, dtype=np.float64)
        pi_n, tau_n = _mie_angular(mu, n_max)
        cn = (2.0 * order + 1.0) / (order * (order + 1.0))
        mix = np.zeros(mu.size)
        for start in range(0, xs.size, 256):  # bounded memory for wide distributions
            block = coeffs[start : start + 256]
            A = np.zeros((len(block), n_max), dtype=np.complex128)
            B = np.zeros_like(A)
            for i, (a, b) in enumerate(block):
                A[i, : len(a)] = a
                B[i, : len(b)] = b
            A *= cn
            B *= cn
            s1 = A @ pi_n + B @ tau_n
            s2 = A @ tau_n + B @ pi_n
            inten = 0.5 * (np.abs(s1) ** 2 + np.abs(s2) ** 2)  # ∝ C_sca · p_d(μ)
            mix += wq[start : start + 256] @ inten
        chi = TWO_PI * (w * mix) @ _leg.legvander(mu, lmax)
        chi = chi / chi[0]
        coef = (2.0 * np.arange(lmax + 1) + 1.0) / FOUR_PI * chi
        # drop the numerically-zero tail beyond the polynomial degree
        nz = np.flatnonzero(np.abs(chi) > 1e-15)
        coef = coef[: int(nz[-1]) + 1]
        return np.ascontiguousarray(coef), float(chi[1]), float(x0)

    def _pdf_mu(self, mu: FloatArray) -> FloatArray:
        return np.maximum(_leg.legval(mu, self._coef), 0.0)

    def pdf(self, theta: ArrayLike) -> FloatArray:
        x, y = _angles_xy(theta)
        return self._pdf_mu(np.where(x < y, 1.0 - x, y - 1.0))

    def pdf_mu(self, mu: ArrayLike) -> FloatArray:
        x, _ = _mu_xy(mu)
        return self._pdf_mu(1.0 - x)

    def mean_cosine(self) -> float:
        return self._g

    def legendre_moments(self) -> FloatArray:
        """χ_l = ∫ p P_l(μ) dω (χ_0 = 1, χ_1 = g)."""
        return np.asarray(self._coef * FOUR_PI / (2.0 * np.arange(self._coef.size) + 1.0))

    def cap_mass(self, x: ArrayLike) -> FloatArray:
        xa = np.clip(np.asarray(x, dtype=np.float64), 0.0, 2.0)
        return np.asarray(np.clip(1.0 - _leg.legval(1.0 - xa, self._cdf_coef), 0.0, 1.0))

    def spec(self) -> str:
        m = self.m_rel
        mtxt = _fmt(m.real) if m.imag == 0 else f"{_fmt(m.real)}{_fmt(m.imag)}j"
        parts = [f"d={_fmt(self.diameter_um)}um", f"m={mtxt}", f"wl={_fmt(self.wavelength_nm)}nm",
                 f"nmed={_fmt(self.n_medium)}"]
        if self.sigma_ln is not None:
            parts.append(f"sigma={_fmt(self.sigma_ln)}")
            if self.n_sizes != 32:
                parts.append(f"nsizes={self.n_sizes}")
            if self.x_step != _MIE_X_STEP:
                parts.append(f"xstep={_fmt(self.x_step)}")
        return "mie:" + ",".join(parts)

    def with_wavelength(self, wavelength_nm: float) -> MiePhase:
        return MiePhase(self.m_rel, wavelength_nm, self.diameter_um, n_medium=self.n_medium,
                        sigma_ln=self.sigma_ln, n_sizes=self.n_sizes, x_step=self.x_step)

    def for_channel(self, channel: str, wavelengths_nm: Mapping[str, float] = CHANNEL_WAVELENGTHS_NM) -> MiePhase:
        """The same particles seen at the representative wavelength of ``channel`` (R/G/B)."""
        if channel not in wavelengths_nm:
            raise ValueError(f"channel = {channel!r} is not one of {sorted(wavelengths_nm)}")
        return self.with_wavelength(wavelengths_nm[channel])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MiePhase):
            return NotImplemented
        return self.spec() == other.spec()

    def __hash__(self) -> int:
        return hash(self.spec())

    def __repr__(self) -> str:
        return f"MiePhase({self.spec()!r}, x={self.size_parameter:.4g}, g={self._g:.6g})"


def _mie_angular(mu: FloatArray, n_max: int) -> tuple[FloatArray, FloatArray]:
    """π_n(μ) = P_n^1/sinθ and τ_n(μ) = dP_n^1/dθ for n = 1 … n_max (rows), by recurrence."""
    pi_n = np.zeros((n_max, mu.size))
    tau_n = np.zeros((n_max, mu.size))
    prev, cur = np.zeros_like(mu), np.ones_like(mu)
    for n in range(1, n_max + 1):
        pi_n[n - 1] = cur
        tau_n[n - 1] = n * mu * cur - (n + 1) * prev
        prev, cur = cur, ((2 * n + 1) * mu * cur - (n + 1) * prev) / n
    return pi_n, tau_n


def mie_rgb(
    m_rel: complex | float,
    diameter_um: float,
    *,
    wavelengths_nm: Mapping[str, float] = CHANNEL_WAVELENGTHS_NM,
    n_medium: float = 1.33,
    sigma_ln: float | None = None,
    n_sizes: int = 32,
    x_step: float = _MIE_X_STEP,
) -> dict[str, MiePhase]:
    """One Mie model per channel (default R/G/B at 600/540/460 nm; m_rel taken as dispersion-free)."""
    return {
        ch: MiePhase(m_rel, wl, diameter_um, n_medium=n_medium, sigma_ln=sigma_ln, n_sizes=n_sizes, x_step=x_step)
        for ch, wl in wavelengths_nm.items()
    }


# --------------------------------------------------------------------------------------------
# grids
# --------------------------------------------------------------------------------------------


def _peak_width_c(g: float) -> float:
    """Width of an HG peak in x = 1 − μ: (1 − |g|)² / (2|g|)."""
    ag = abs(g)
    return (1.0 - ag) ** 2 / (2.0 * ag)


def phase_grid(
    g: float | Sequence[float] = 0.0,
    n: int = DEFAULT_GRID_N,
    *,
    uniform_fraction: float = 0.2,
    lobe_weights: Sequence[float] | None = None,
) -> FloatArray:
    """θ grid (radians, 0 … π, ``n`` strictly increasing samples) for phase functions peaked like HG(g).

    The node density is a blend: ``uniform_fraction`` of it uniform in θ (for plots and ripples),
    the rest uniform in ln(x + c) with x = 1 − μ measured from the peak (θ = 0 for g > 0, θ = π for
    g < 0) and c = (1 − |g|)²/(2|g|) the HG peak width — on which HG is ∝ (x + c)^{-3/2}, a pure
    exponential, so its sampling error is the same in every decade.  With several g (two lobes) the
    peak-refined part is shared among them in proportion to w^{1/3}·ln(1 + 2/c) (``lobe_weights``
    w: the lobes' shares of the mass, default equal): sharp, heavy lobes get the nodes.  With the default n the trapezoid rule in μ and the
    exact integral of the :class:`TabulatedPhase` interpolant integrate HG(g) to within 1e-6 of 1
    for |g| ≤ 0.999; a uniform θ grid of the same size is off by ~1e-2 at g = 0.999.
    """
    n = _check_n(n, "n", 3)
    gs = [float(g)] if isinstance(g, int | float | np.floating) else [float(v) for v in g]
    if not gs:
        raise ValueError("g is empty")
    for i, gv in enumerate(gs):
        _check_g(f"g[{i}]" if len(gs) > 1 else "g", gv)
    if lobe_weights is None:
        lw = [1.0] * len(gs)
    else:
        lw = [finite_number("lobe_weights", w) for w in lobe_weights]
        if len(lw) != len(gs) or any(w < 0 for w in lw) or sum(lw) <= 0:
            raise ValueError(f"lobe_weights = {lobe_weights!r} must be {len(gs)} values ≥ 0, not all zero")
    shares = [w ** (1.0 / 3.0) * (math.log1p(2.0 / _peak_width_c(gv)) if abs(gv) >= 1e-3 else 1.0)
              for w, gv in zip(lw, gs, strict=True)]
    shares = [s_ / sum(shares) for s_ in shares]
    fu = finite_number("uniform_fraction", uniform_fraction)
    if not 0.0 <= fu <= 1.0:
        raise ValueError(f"uniform_fraction = {uniform_fraction!r} must lie in [0, 1]")

    def cdf(theta: FloatArray) -> FloatArray:
        x, y = _angles_xy(theta)
        acc = np.zeros_like(theta)
        for gv, share in zip(gs, shares, strict=True):
            if abs(gv) < 1e-3:
                acc += share * 0.5 * x  # uniform in μ
                continue
            c = _peak_width_c(gv)
            # node density ∝ (x + c)^{-1/6} per unit ln(x + c): the cube root of HG's mass density
            # there, which minimises the summed O(h²) error of the trapezoid/log-linear rules
            span = -math.expm1(-math.log1p(2.0 / c) / 6.0)
            if gv > 0:
                acc += share * -np.expm1(-np.log1p(x / c) / 6.0) / span
            else:
                acc += share * (1.0 + np.expm1(-np.log1p(y / c) / 6.0) / span)
        return (1.0 - fu) * acc + fu * theta / math.pi

    target = np.linspace(0.0, 1.0, n)
    lo = np.zeros(n)
    hi = np.full(n, math.pi)
    for _ in range(64):
        mid = 0.5 * (lo + hi)
        below = cdf(mid) < target
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    theta = 0.5 * (lo + hi)
    theta[0], theta[-1] = 0.0, math.pi
    if np.any(np.diff(theta) <= 0):  # only if n is absurdly large for float64
        raise ValueError(f"n = {n} is too large for a strictly increasing float64 grid")
    return theta


def grid_for(model: Any, n: int = DEFAULT_GRID_N) -> FloatArray:
    """A :func:`phase_grid` suited to ``model``: its lobes (HG, 2HG), its diffraction peak (Mie)."""
    if isinstance(model, HenyeyGreenstein):
        return phase_grid(model.g, n)
    if isinstance(model, TwoLobeHG):
        lobes = [(gv, w) for gv, w in ((model.g1, model.weight), (model.g2, 1.0 - model.weight)) if w > 0]
        return phase_grid([gv for gv, _ in lobes], n, lobe_weights=[w for _, w in lobes])
    if isinstance(model, MiePhase):
        # diffraction lobe of the largest relevant size: width ~1/x in θ, 1/(2x²) in x
        xmax = model.size_parameter * (math.exp(2.0 * model.sigma_ln) if model.sigma_ln else 1.0)
        c = min(0.5 / xmax**2, _peak_width_c(max(min(model.mean_cosine(), 0.9999), 1e-3)))
        # the g whose HG peak width is c: (1−g)²/(2g) = c
        g_eq = 1.0 + c - math.sqrt(c * c + 2.0 * c)
        return phase_grid(min(max(g_eq, 0.0), 0.9999), n)
    if isinstance(model, TabulatedPhase):
        return np.asarray(model.theta)
    return phase_grid(_check_g("mean_cosine", model.mean_cosine()), n)


# --------------------------------------------------------------------------------------------
# specs
# --------------------------------------------------------------------------------------------

_LENGTH_UNITS_UM = {"um": 1.0, "µm": 1.0, "μm": 1.0, "nm": 1e-3, "mm": 1e3}
_WAVELENGTH_UNITS_NM = {"nm": 1.0, "um": 1e3, "µm": 1e3, "μm": 1e3}


def _with_unit(key: str, text: str, units: Mapping[str, float], default: str) -> float:
    m = re.fullmatch(r"\s*([-+0-9.eE]+)\s*([a-zA-Zµμ]*)\s*", text)
    if not m:
        raise ValueError(f"mie spec: {key}={text!r} is not a number with an optional unit")
    unit = m.group(2) or default
    if unit not in units:
        raise ValueError(f"mie spec: {key}={text!r} has unit {unit!r}; use one of {sorted(units)}")
    return finite_number(f"mie spec {key}", m.group(1)) * units[unit]


def _parse_floats(kind: str, body: str, count: int, names: Sequence[str]) -> list[float]:
    parts = [p.strip() for p in body.split(",")]
    if len(parts) != count:
        raise ValueError(f"{kind} spec needs {count} comma-separated numbers ({', '.join(names)}), got {body!r}")
    out = []
    for nm, p in zip(names, parts, strict=True):
        try:
            v = float(p)
        except ValueError:
            raise ValueError(f"{kind} spec: {nm} = {p!r} is not a number") from None
        if not math.isfinite(v):
            raise ValueError(f"{kind} spec: {nm} = {p!r} must be finite")
        out.append(v)
    return out


def _load_table(body: str, channel: str | None, base_dir: Path | None) -> TabulatedPhase:
    text = body.strip()
    if text.startswith("{"):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"table spec: inline JSON is invalid ({exc})") from None
        return TabulatedPhase.from_record(_pick_channel(data, channel, "inline table"))
    path = Path(text)
    if base_dir is not None and not path.is_absolute():
        path = base_dir / path
    if not path.is_file():
        raise ValueError(f"table spec: file {text!r} does not exist")
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise ValueError(f"table spec: {text!r} is not valid JSON ({exc})") from None
        return TabulatedPhase.from_record(_pick_channel(data, channel, text), source=text)
    rows: list[tuple[float, float]] = []
    for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        cells = [c.strip() for c in re.split(r"[,;\s]+", line) if c.strip()]
        try:
            a, b = float(cells[0]), float(cells[1])
        except (ValueError, IndexError):
            if not rows:  # a header line
                continue
            raise ValueError(f"table spec: {text}:{lineno}: expected 'theta_rad, p' but got {line!r}") from None
        rows.append((a, b))
    if not rows:
        raise ValueError(f"table spec: {text!r} holds no (theta, p) rows")
    arr = np.asarray(rows)
    return TabulatedPhase(arr[:, 0], arr[:, 1], source=text)


def _pick_channel(data: Any, channel: str | None, what: str) -> Any:
    if isinstance(data, Mapping) and "theta" not in data:
        tables = data.get("tables", data)
        if isinstance(tables, Mapping):
            if channel is None:
                raise ValueError(f"table spec: {what} holds tables for {sorted(tables)}; say which channel")
            if channel not in tables:
                raise ValueError(f"table spec: {what} has no table for channel {channel!r} (has {sorted(tables)})")
            return tables[channel]
        if isinstance(tables, list):
            for t in tables:
                if isinstance(t, Mapping) and t.get("channel") == channel:
                    return t
            raise ValueError(f"table spec: {what} has no table for channel {channel!r}")
    return data


def parse_phase_spec(spec: str, *, channel: str | None = None, base_dir: str | Path | None = None) -> PhaseModel:
    """Build a phase model from a short text spec.

    - ``hg:G`` — Henyey–Greenstein, e.g. ``hg:0.9``.
    - ``2hg:W,G1,G2`` — w·HG(g1) + (1−w)·HG(g2), e.g. ``2hg:0.8,0.9,-0.3``.
    - ``mie:KEY=VALUE,...`` — spheres (:class:`MiePhase`).  Keys: ``d`` diameter (unit ``um``
      default, or ``nm``/``mm``), ``m`` relative index (``1.2`` or complex ``1.2-0.001j``),
      ``wl`` vacuum wavelength (``nm`` default, or ``um``), ``nmed`` index of the liquid (1.33),
      ``sigma`` σ of ln d for a log-normal size distribution, ``nsizes`` / ``xstep`` the least
      number of sizes and the size-parameter step of its average.
      E.g. ``mie:d=1.0um,m=1.2,wl=550nm`` or ``mie:d=0.8um,m=1.1,sigma=0.3``.  Without ``wl``
      the wavelength of ``channel`` is used (R/G/B = 600/540/460 nm, :data:`CHANNEL_WAVELENGTHS_NM`),
      so one spec gives the per-channel models of a frame.
    - ``table:FILE`` — CSV/whitespace text with columns θ (radians) and p (header and ``#``
      comments allowed), or JSON with keys ``theta`` and ``values`` (a ``PhaseFunctionTable``), or
      a JSON mapping channel → such a table (``channel`` picks one); ``table:{...}`` is inline JSON.
      Relative paths are taken from ``base_dir`` when given.

    Any scale of the table values is accepted: tables are normalised exactly.  A malformed spec
    raises ValueError naming the bad part.
    """
    if not isinstance(spec, str):
        raise ValueError(f"phase spec = {spec!r} must be a string such as 'hg:0.9'")
    kind, sep, body = spec.strip().partition(":")
    kind = kind.strip().lower()
    if not sep:
        raise ValueError(f"phase spec {spec!r} has no 'kind:' prefix (hg:, 2hg:, mie:, table:)")
    if channel is not None and channel not in CHANNEL_WAVELENGTHS_NM:
        raise ValueError(f"channel = {channel!r} is not one of R, G, B")
    if kind == "hg":
        (g,) = _parse_floats("hg", body, 1, ["g"])
        return HenyeyGreenstein(g)
    if kind == "2hg":
        w, g1, g2 = _parse_floats("2hg", body, 3, ["weight", "g1", "g2"])
        return TwoLobeHG(w, g1, g2)
    if kind == "mie":
        opts: dict[str, str] = {}
        for part in body.split(","):
            key, eq, val = part.partition("=")
            key = key.strip().lower()
            if not eq or not key or not val.strip():
                raise ValueError(f"mie spec: {part.strip()!r} is not KEY=VALUE (in {spec!r})")
            if key in opts:
                raise ValueError(f"mie spec: key {key!r} given twice")
            opts[key] = val.strip()
        allowed = {"d", "m", "wl", "nmed", "sigma", "nsizes", "xstep"}
        unknown = sorted(set(opts) - allowed)
        if unknown:
            raise ValueError(f"mie spec: unknown key(s) {unknown}; allowed {sorted(allowed)}")
        for req in ("d", "m"):
            if req not in opts:
                raise ValueError(f"mie spec: missing {req}= (in {spec!r})")
        d_um = _with_unit("d", opts["d"], _LENGTH_UNITS_UM, "um")
        try:
            m_rel = complex(opts["m"].replace(" ", ""))
        except ValueError:
            raise ValueError(f"mie spec: m={opts['m']!r} is not a number") from None
        if "wl" in opts:
            wl = _with_unit("wl", opts["wl"], _WAVELENGTH_UNITS_NM, "nm")
        elif channel is not None:
            wl = CHANNEL_WAVELENGTHS_NM[channel]
        else:
            raise ValueError("mie spec: missing wl= (or pass channel='R'|'G'|'B')")
        nmed = finite_number("mie spec nmed", opts.get("nmed", "1.33"))
        sigma = finite_number("mie spec sigma", opts["sigma"]) if "sigma" in opts else None
        try:
            nsizes = int(opts.get("nsizes", "32"))
        except ValueError:
            raise ValueError(f"mie spec: nsizes={opts['nsizes']!r} is not an integer") from None
        xstep = finite_number("mie spec xstep", opts.get("xstep", repr(_MIE_X_STEP)))
        return MiePhase(m_rel, wl, d_um, n_medium=nmed, sigma_ln=sigma, n_sizes=nsizes, x_step=xstep)
    if kind == "table":
        if not body.strip():
            raise ValueError("table spec: missing FILE after 'table:'")
        return _load_table(body, channel, None if base_dir is None else Path(base_dir))
    raise ValueError(f"phase spec {spec!r}: unknown kind {kind!r}; use hg:, 2hg:, mie: or table:")


# --------------------------------------------------------------------------------------------
# fits
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PhaseFit:
    """A parametric model fitted to a table: ``model`` (normalised), its ``params`` (``scale`` is the
    fitted factor data/model), rms of the weighted log residual, points used, and AIC/BIC."""

    model: HenyeyGreenstein | TwoLobeHG
    params: dict[str, float]
    residual_rms_log: float
    n_points: int
    theta_range: tuple[float, float]
    aic: float
    bic: float

    @property
    def kind(self) -> str:
        return self.model.name

    def to_record(self) -> PhaseFitRecord:
        """As the catalogue's ``schemas.PhaseFit`` record."""
        from phasecat.schemas.phase import PhaseFit as Record

        return Record(
            model=self.model.name,
            params=dict(self.params),
            theta_range=self.theta_range,
            residual_rms_log=self.residual_rms_log,
            n_points=self.n_points,
        )


@dataclass(frozen=True)
class _FitData:
    theta: FloatArray
    logv: FloatArray
    w: FloatArray
    x: FloatArray
    y: FloatArray
    theta_range: tuple[float, float]
    chi2_weights: bool


def _fit_data(theta: ArrayLike, values: ArrayLike, theta_range: tuple[float, float] | None,
              weights: ArrayLike | None) -> _FitData:
    th = np.asarray(theta, dtype=np.float64).ravel()
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size != th.size:
        raise ValueError(f"values has {v.size} samples but theta has {th.size}")
    for nm, arr in (("theta", th), ("values", v)):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise ValueError(f"{nm}[{bad[0]}] = {arr[bad[0]]!r} is not finite")
    if weights is None:
        w = np.ones_like(th)
    else:
        w = np.asarray(weights, dtype=np.float64).ravel()
        if w.size != th.size:
            raise ValueError(f"weights has {w.size} samples but theta has {th.size}")
        bad = np.flatnonzero(~np.isfinite(w) | (w < 0))
        if bad.size:
            raise ValueError(f"weights[{bad[0]}] = {w[bad[0]]!r} must be finite and ≥ 0")
    if theta_range is None:
        lo, hi = 0.0, math.pi
    else:
        try:
            lo, hi = (float(theta_range[0]), float(theta_range[1]))
        except (TypeError, IndexError, ValueError):
            raise ValueError(f"theta_range = {theta_range!r} must be (lo, hi) in radians") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"theta_range = {theta_range!r} must be finite with lo < hi")
    sel = (th >= lo) & (th <= hi) & (v > 0) & (w > 0)
    if np.count_nonzero(sel) < 5:
        raise ValueError(
            f"only {np.count_nonzero(sel)} positive samples with weight > 0 in theta_range = ({lo!r}, {hi!r}); "
            "a fit needs at least 5"
        )
    x, y = _angles_xy(th[sel])
    return _FitData(th[sel], np.log(v[sel]), w[sel], x, y, (lo, hi), weights is not None)


def _profiled(d: _FitData, logm: FloatArray) -> tuple[float, float]:
    """Best log-scale for a model shape, and the weighted residual sum of squares."""
    r = d.logv - logm
    ls = float(np.sum(d.w * r) / np.sum(d.w))
    return ls, float(np.sum(d.w * (r - ls) ** 2))


def _criteria(d: _FitData, rss: float, k: int) -> tuple[float, float]:
    n = d.theta.size
    if d.chi2_weights:  # weights are 1/σ² of ln p: rss is χ²
        base = rss
    else:  # unknown σ, Gaussian in ln p
        base = n * math.log(max(rss / n, 1e-24))
    return base + 2.0 * k, base + k * math.log(n)


def _g_of(q: float) -> float:
    return _FIT_G_MAX * math.tanh(q)


def _q_of(g: float) -> float:
    return math.atanh(max(min(g / _FIT_G_MAX, 1 - 1e-12), -1 + 1e-12))


def _finish(d: _FitData, model: HenyeyGreenstein | TwoLobeHG, params: dict[str, float], k: int) -> PhaseFit:
    logm = np.log(model._pdf_xy(d.x, d.y) if isinstance(model, TwoLobeHG) else _hg_pdf_xy(model.g, d.x, d.y))
    ls, rss = _profiled(d, logm)
    params = {**params, "scale": math.exp(ls)}
    aic, bic = _criteria(d, rss, k)
    rms = math.sqrt(rss / float(np.sum(d.w)))
    return PhaseFit(model, params, rms, int(d.theta.size), d.theta_range, aic, bic)


def fit_hg(
    theta: ArrayLike,
    values: ArrayLike,
    *,
    theta_range: tuple[float, float] | None = None,
    weights: ArrayLike | None = None,
) -> PhaseFit:
    """Least-squares fit of c·HG(g) to ``values`` in log space over ``theta_range`` (radians).

    Minimises Σ w_i (ln v_i − ln c − ln HG(θ_i; g))² over g and the scale c (profiled out exactly),
    using samples with v > 0 inside the range.  ``weights`` (≥ 0) are typically 1/σ² of ln v, i.e.
    (v/σ_v)²; with them AIC/BIC use χ², without them the residual variance.
    """
    from scipy.optimize import least_squares

    d = _fit_data(theta, values, theta_range, weights)
    sw = np.sqrt(d.w)

    def resid(q: FloatArray) -> FloatArray:
        logm = np.log(_hg_pdf_xy(_g_of(float(q[0])), d.x, d.y))
        r = d.logv - logm
        ls = np.sum(d.w * r) / np.sum(d.w)
        return np.asarray(sw * (r - ls))

    grid = np.linspace(-0.99, 0.999, 61)
    costs = [float(np.sum(resid(np.array([_q_of(g)])) ** 2)) for g in grid]
    best = float(grid[int(np.argmin(costs))])
    sol = least_squares(resid, x0=[_q_of(best)], method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    g = _g_of(float(sol.x[0]))
    return _finish(d, HenyeyGreenstein(g), {"g": g}, k=2)


def fit_two_lobe_hg(
    theta: ArrayLike,
    values: ArrayLike,
    *,
    theta_range: tuple[float, float] | None = None,
    weights: ArrayLike | None = None,
) -> PhaseFit:
    """Least-squares fit of c·[w·HG(g1) + (1 − w)·HG(g2)] in log space (see :func:`fit_hg`).

    Multi-start (a coarse grid of (w, g1, g2) ranked by cost, the best few refined); the result is
    ordered so that g1 ≥ g2.
    """
    from scipy.optimize import least_squares

    d = _fit_data(theta, values, theta_range, weights)
    sw = np.sqrt(d.w)
    p1_cache: dict[float, FloatArray] = {}

    def lobe(g: float) -> FloatArray:
        if g not in p1_cache:
            p1_cache[g] = _hg_pdf_xy(g, d.x, d.y)
        return p1_cache[g]

    def resid_params(w: float, g1: float, g2: float, cached: bool = False) -> FloatArray:
        if cached:
            m = w * lobe(g1) + (1 - w) * lobe(g2)
        else:
            m = w * _hg_pdf_xy(g1, d.x, d.y) + (1 - w) * _hg_pdf_xy(g2, d.x, d.y)
        r = d.logv - np.log(np.maximum(m, 1e-300))
        ls = np.sum(d.w * r) / np.sum(d.w)
        return np.asarray(sw * (r - ls))

    def unpack(z: FloatArray) -> tuple[float, float, float]:
        w = 1.0 / (1.0 + math.exp(-float(np.clip(z[0], -40, 40))))
        return w, _g_of(float(z[1])), _g_of(float(z[2]))

    def resid(z: FloatArray) -> FloatArray:
        return resid_params(*unpack(z))

    starts = []
    for g1 in (0.3, 0.5, 0.7, 0.8, 0.9, 0.95, 0.98, 0.995):
        for g2 in (-0.7, -0.4, -0.1, 0.2, 0.5, 0.7, 0.85, 0.93):
            if g2 >= g1:
                continue
            for w in (0.1, 0.3, 0.6, 0.85, 0.97):
                starts.append((float(np.sum(resid_params(w, g1, g2, cached=True) ** 2)), w, g1, g2))
    starts.sort()
    best = None
    for _, w, g1, g2 in starts[:6]:
        z0 = np.array([math.log(w / (1 - w)), _q_of(g1), _q_of(g2)])
        sol = least_squares(resid, x0=z0, method="trf", xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=2000)
        if best is None or sol.cost < best.cost:
            best = sol
    assert best is not None
    w, g1, g2 = unpack(best.x)
    if g2 > g1:
        w, g1, g2 = 1.0 - w, g2, g1
    model = TwoLobeHG(w, g1, g2)
    return _finish(d, model, {"weight": w, "g1": g1, "g2": g2}, k=4)


def fit_best(
    theta: ArrayLike,
    values: ArrayLike,
    *,
    theta_range: tuple[float, float] | None = None,
    weights: ArrayLike | None = None,
    criterion: str = "bic",
) -> PhaseFit:
    """Fit HG and two-lobe HG and return the one with the lower ``criterion`` ('bic' or 'aic')."""
    if criterion not in ("bic", "aic"):
        raise ValueError(f"criterion = {criterion!r} must be 'bic' or 'aic'")
    one = fit_hg(theta, values, theta_range=theta_range, weights=weights)
    two = fit_two_lobe_hg(theta, values, theta_range=theta_range, weights=weights)
    return two if getattr(two, criterion) < getattr(one, criterion) else one
