"""Shared numerics of the phase-function models: constants, angle conversions and argument checks.

Angles θ are in radians, μ = cosθ, p in sr⁻¹ with ∫ p dω = 1.  Near a forward peak everything is
computed in x = 1 − μ = 2 sin²(θ/2) (and y = 1 + μ = 2 cos²(θ/2) near the backward direction),
never as 1 − cosθ, which would lose all digits there: :func:`_angles_xy` and :func:`_mu_xy` give
both.  Also here: the inverse of a forward-cap mass (the sampling table of any model with an exact
CDF) and the immutability mixin of the models.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validation import finite_number

FloatArray = NDArray[np.float64]

FOUR_PI = 4.0 * math.pi
TWO_PI = 2.0 * math.pi

#: Default number of θ samples of :func:`phase_grid`; with it the trapezoid rule in μ and the
#: exact integral of the :class:`TabulatedPhase` interpolant of HG(g) are within 1e-6 of 1 for
#: |g| ≤ 0.999 (see tests/unit/test_phase.py and ``python -m bench.accuracy_report``).
DEFAULT_GRID_N = 8193

#: Default number of entries of a sampling table (inverse CDF in μ).
DEFAULT_SAMPLING_N = 4097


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
