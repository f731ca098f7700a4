"""θ grids refined at the forward (or backward) peak of a phase function.

:func:`phase_grid` places nodes so that the trapezoid rule in μ and the exact integral of the
tabulated interpolant stay accurate for peaks as sharp as HG(0.999); :func:`grid_for` picks the
grid suited to one model (its lobes, its diffraction peak).  Angles in radians, 0 … π.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .._validation import finite_number
from ._base import DEFAULT_GRID_N, FloatArray, _angles_xy, _check_g, _check_n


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
    """A :func:`phase_grid` suited to ``model``: its own ``theta_grid(n)`` where it has one (HG and 2HG
    refine at their lobes, Mie at its diffraction peak, a table keeps its nodes), else a grid refined for
    an HG lobe of the model's mean cosine.  Dispatching on the model's method keeps this module free of
    the model classes (they use it)."""
    own = getattr(model, "theta_grid", None)
    if callable(own):
        return np.asarray(own(n), dtype=np.float64)
    return phase_grid(_check_g("mean_cosine", model.mean_cosine()), n)
