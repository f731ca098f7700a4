"""Quadrature rules and the disc-overlap integrals shared by the pointwise model and the K matrix.

Gauss–Legendre rules on [0, 1] and on panels, the θ-panel grading used for forward peaks, the
stable ∫ e^{−k s} ds, and the two-circle geometry of a uniform beam disc (radius a, mm) seen from a
circle of radius R (mm) on the screen.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
HALF_PI = 0.5 * math.pi

#: Gauss–Legendre points per θ panel of the E1 quadrature.
ORDER = 12
#: Geometric grading of the θ panels away from the lower limit (fraction of the range).
GRADE = np.geomspace(1e-9, 1.0, 46)
#: Uniform θ panels added to the graded ones (resolve Mie ripples at large angles).
UNIFORM = np.linspace(0.0, 1.0, 33)


@lru_cache(maxsize=16)
def gauss_legendre(m: int) -> tuple[FloatArray, FloatArray]:
    """Nodes and weights of the m-point Gauss–Legendre rule on [0, 1] (weights sum to 1)."""
    x, w = np.polynomial.legendre.leggauss(m)
    return 0.5 * (x + 1.0), 0.5 * w


def composite(breaks: FloatArray, m: int = ORDER) -> tuple[FloatArray, FloatArray]:
    """Nodes and weights of m-point Gauss–Legendre on each panel of ``breaks`` (sorted, deduplicated here).

    Parameters
    ----------
    breaks : ndarray
        Panel ends, in the unit of the integration variable (radians for θ, mm for s).
    m : int
        Points per panel.

    Returns
    -------
    tuple of ndarray
        Nodes and weights, one entry per point; zero-width panels contribute none.
    """
    b = np.unique(breaks)
    x, w = gauss_legendre(m)
    lo, width = b[:-1], np.diff(b)
    keep = width > 0
    lo, width = lo[keep], width[keep]
    return (lo[:, None] + width[:, None] * x).ravel(), (width[:, None] * w).ravel()


@lru_cache(maxsize=1)
def unit_rule() -> tuple[FloatArray, FloatArray]:
    """The graded-plus-uniform θ rule on [0, 1], to be scaled onto [θ0, π/2]."""
    return composite(np.concatenate([[0.0], GRADE, UNIFORM]))


def neg_expm1_over(k: FloatArray, v: FloatArray) -> FloatArray:
    """∫₀^v e^{−k s} ds = −expm1(−k v)/k, exact as k → 0 (k in mm⁻¹, v in mm; result in mm)."""
    kv = k * v
    small = np.abs(kv) < 1e-10
    kk = np.where(small, 1.0, k)
    return np.where(small, v * (1.0 - 0.5 * kv), -np.expm1(-kv) / kk)


def overlap_factors(delta: FloatArray, R: float, a: float) -> tuple[FloatArray, ...]:
    """(a + R − s, s + a − R, s + R − a, s + a + R) for s = |R − a| + δ, free of cancellation.

    These are the factors of the two-circle geometry (circle of radius a centred at distance s
    from the centre of a circle of radius R; all in mm); forming them from δ keeps full precision
    when R ≫ a, where 1 − cos of the overlap angles is ~(a/R)².
    """
    if R >= a:
        return 2.0 * a - delta, delta, 2.0 * (R - a) + delta, 2.0 * R + delta
    return 2.0 * R - delta, 2.0 * (a - R) + delta, delta, 2.0 * a + delta


def overlap_integral(
    u: FloatArray, k: FloatArray, lo: float, hi: float, t: FloatArray, wt: FloatArray,
    weight: Callable[[FloatArray], FloatArray],
) -> FloatArray:
    """∫_lo^{min(u, hi)} weight(s − lo) e^{−k s} ds (0 where u ≤ lo), by s = lo + (v − lo)(1 − cos t)/2.

    Parameters
    ----------
    u : ndarray
        Upper limit per θ point, mm (the radius L·tanθ where the ray from the top meets the screen).
    k : ndarray
        Slant attenuation rate per θ point, mm⁻¹.
    lo, hi : float
        The range of s, mm, where ``weight`` is not constant (|R − a| … R + a).
    t, wt : ndarray
        A rule on [0, π] for the substitution variable t (removes the √ end behaviour).
    weight : callable
        The overlap weight as a function of δ = s − lo, mm.

    Returns
    -------
    ndarray
        The integral per θ point, mm.  Where u ≥ hi the nodes do not depend on u: the weight
        function is evaluated once for all θ.
    """
    out = np.zeros_like(u)
    full = u >= hi
    part = (u > lo) & ~full
    half = 0.5 * (hi - lo)
    if np.any(full):
        delta = half * (1.0 - np.cos(t))
        fw = weight(delta) * half * np.sin(t) * wt
        kf = k[full]
        out[full] = np.exp(-kf * lo) * (np.exp(-kf[:, None] * delta[None, :]) @ fw)
    if np.any(part):
        hp = 0.5 * (u[part] - lo)
        delta = hp[:, None] * (1.0 - np.cos(t))[None, :]
        jac = hp[:, None] * np.sin(t)[None, :]
        out[part] = (weight(delta) * np.exp(-k[part][:, None] * (lo + delta)) * jac) @ wt
    return out
