"""Exact single-scattering forward model of the screen irradiance (docs/physics.md §2).

A pencil beam of power P0 enters the liquid top at the origin and travels +z to the screen at
z = L.  Light scattered once at height h above the screen, at polar angle θ, reaches the screen at
r = h·tanθ; with index-matched boundaries the screen irradiance is

    E1(r) = (σs P0 / r) ∫_{θ0}^{π/2} p(θ) cosθ exp(−σt [L + r tan(θ/2)]) dθ,   θ0 = atan(r/L)

(L − h + h/cosθ = L + r tan(θ/2) for h = r/tanθ: the slant path written without cancellation).

Units: r, L, beam radius in mm; σt, σs in mm⁻¹; p in sr⁻¹ with ∫ p dω = 1; E in power/mm².

Quadrature.  For forward peaks (HG g up to 0.999, Mie diffraction lobes) the integrand varies on
the scale of the peak width near θ = 0 and on the scale θ0 near the lower limit, so θ is split into
panels graded geometrically away from θ0 (down to 1e-9 of the range) plus uniform panels for
ripples, each integrated by Gauss–Legendre.  It agrees with an independent adaptive quadrature over
depth to ~1e-12 (tests/unit/test_forward.py; ``python -m bench.accuracy_report``).

A finite beam (uniform disc of radius a) is the pencil E1 convolved with the disc; writing the
convolution in polar coordinates about the beam axis, the 1/r of E1 cancels and
E(r) = σs P0 e^{−σt L}/(π a²) ∫ p(θ) cosθ Q(θ) dθ with Q(θ) = ∫₀^{min(r+a, L tanθ)} α(s) e^{−k s} ds,
α(s) the angle of the circle of radius s inside the disc, k = σt tan(θ/2): no singular integrand.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..phase import PhaseModel, TabulatedPhase
from ._inputs import check_beam, check_medium, check_phase, check_radii, screen_weight
from ._quadrature import (
    GRADE,
    HALF_PI,
    UNIFORM,
    composite,
    gauss_legendre,
    neg_expm1_over,
    overlap_factors,
    overlap_integral,
    unit_rule,
)

__all__ = [
    "paper_eq6_flux",
    "single_scattering_irradiance",
    "single_scattering_irradiance_depth_integral",
    "unscattered_power",
]

FloatArray = NDArray[np.float64]

#: Elements per vectorised chunk (memory bound).
_CHUNK = 1_500_000


#: A tabulated phase has kinks at its nodes; up to this many below π/2 become panel breaks (finer
#: tables have kinks too small to matter: E1 within ~5e-8 of the exact interpolant integral).
_KINK_MAX = 512
#: The same for the finite-beam E1, whose inner integral makes every θ node dearer.
_KINK_MAX_DISC = 96
_KINK_ORDER = 6


class _ScreenWeighted:
    """p(θ)·T(θ): a phase model seen through a screen of angular response T (same kinks as p)."""

    def __init__(self, base: Any, response: Callable[[FloatArray], FloatArray]) -> None:
        self.base = base
        self.response = response

    def pdf(self, theta: Any) -> FloatArray:
        th = np.asarray(theta, dtype=np.float64)
        return np.asarray(self.base.pdf(th), dtype=np.float64) * screen_weight(self.response, th)


def _model_kinks(model: PhaseModel, limit: int = _KINK_MAX) -> FloatArray:
    """Angles in (0, π/2) where the pdf's derivative jumps (the nodes of a TabulatedPhase)."""
    model = getattr(model, "base", model)
    if isinstance(model, TabulatedPhase):
        th = np.asarray(model.theta)
        k = th[(th > 0) & (th < HALF_PI)]
        if k.size <= limit:
            return k
    return np.empty(0)


def _rows_rule(lo: FloatArray, kinks: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Rows of θ nodes and weights on [lo_i, π/2]: panels graded from lo_i, split at ``kinks``."""
    span = HALF_PI - lo
    if kinks.size == 0:
        tau, omega = unit_rule()
        return lo[:, None] + span[:, None] * tau[None, :], span[:, None] * omega[None, :]
    unit = np.unique(np.concatenate([[0.0], GRADE, UNIFORM]))
    b = np.concatenate([lo[:, None] + span[:, None] * unit[None, :],
                        np.clip(kinks[None, :], lo[:, None], HALF_PI)], axis=1)
    b.sort(axis=1)
    x, w = gauss_legendre(_KINK_ORDER)
    width = np.diff(b, axis=1)
    th = (b[:, :-1, None] + width[..., None] * x).reshape(lo.size, -1)
    return th, (width[..., None] * w).reshape(lo.size, -1)


# --------------------------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------------------------


def unscattered_power(*, depth_mm: float, sigma_t: float, power: float = 1.0) -> float:
    """Power of the unscattered beam at the screen: P0 · exp(−σt L)."""
    L, st, _, P = check_medium(depth_mm, sigma_t, None, power)
    return P * math.exp(-st * L)


def single_scattering_irradiance(
    r_mm: ArrayLike,
    *,
    phase: PhaseModel | str,
    depth_mm: float,
    sigma_t: float,
    sigma_s: float,
    power: float = 1.0,
    beam_radius_mm: float = 0.0,
    screen_response: Callable[[FloatArray], FloatArray] | None = None,
) -> FloatArray:
    """Single-scattering screen irradiance E1(r), power/mm², vectorised over ``r_mm`` (mm).

    Exact in the geometry of docs/physics.md §2 (slant-path attenuation included).  With
    ``beam_radius_mm`` = a > 0 the beam is a uniform disc of radius a and total power ``power``:
    E1 is the pencil result convolved with that disc (finite everywhere, also at r = 0).
    ``phase`` is a phase model or a spec such as ``"hg:0.9"``.  ``screen_response`` T(θ) (θ in rad,
    the incidence angle on the screen, which for single scattering is the scattering angle) weights
    the light arriving at each angle: the result is then what the camera sees, ∫ p·T … dθ, in the
    units of irradiance at normal incidence.
    """
    L, st, ss, P = check_medium(depth_mm, sigma_t, sigma_s, power)
    a = check_beam(beam_radius_mm)
    r = check_radii(r_mm, a)
    model: Any = check_phase(phase)
    if screen_response is not None:
        model = _ScreenWeighted(model, screen_response)  # p·T: the integrands only call pdf
    flat = r.ravel()
    if a == 0:
        out = _e1_pencil(flat, model, L, st) * (ss * P)
    else:
        out = np.array([_e1_disc(float(ri), a, model, L, st) for ri in flat]) * (ss * P)
    return out.reshape(r.shape)


def _e1_pencil(r: FloatArray, model: PhaseModel, L: float, st: float) -> FloatArray:
    """E1 / (σs P0) for a pencil beam at radii r > 0."""
    kinks = _model_kinks(model)
    out = np.empty(r.size)
    step = max(1, _CHUNK // (unit_rule()[0].size + _KINK_ORDER * kinks.size))
    for i in range(0, r.size, step):
        rr = r[i : i + step]
        th, w = _rows_rule(np.arctan2(rr, L), kinks)
        f = model.pdf(th) * np.cos(th) * np.exp(-st * (L + rr[:, None] * np.tan(0.5 * th)))
        out[i : i + step] = np.sum(f * w, axis=1) / rr
    return out


def _alpha_delta(delta: FloatArray, r: float, a: float) -> FloatArray:
    """Angle α (0 … 2π) of the circle of radius s = |r − a| + δ about the beam axis that lies
    inside the disc of radius a centred at distance r: 2·acos((s² + r² − a²)/(2rs)), stably."""
    f1, f2, f3, f4 = overlap_factors(delta, r, a)
    return 4.0 * np.arctan2(np.sqrt(np.maximum(f1 * f2, 0.0)), np.sqrt(np.maximum(f3 * f4, 0.0)))


def _alpha(s: FloatArray, r: float, a: float) -> FloatArray:
    """α(s) for any s ≥ 0 (2π inside a − r, 0 outside |r − a| … r + a)."""
    s = np.asarray(s, dtype=np.float64)
    lo, hi = abs(r - a), r + a
    inside = np.clip(s, lo, hi) - lo
    out = _alpha_delta(inside, r, a)
    return np.where(s >= hi, 0.0, np.where(s <= lo, 2.0 * math.pi if r < a else 0.0, out))


@lru_cache(maxsize=1)
def _t_rule() -> tuple[FloatArray, FloatArray]:
    # t ∈ [0, π] with s = lo + (v − lo)(1 − cos t)/2: removes the √ end behaviour of α(s);
    # panels graded near t = 0 resolve the scale |r − a| when r ≈ a
    return composite(math.pi * np.concatenate([[0.0], np.geomspace(1e-4, 1.0, 9)]), 8)


def _q_disc(theta: FloatArray, r: float, a: float, L: float, st: float) -> FloatArray:
    """Q(θ) = ∫₀^{min(r+a, L tanθ)} α(s) e^{−k s} ds, k = σt tan(θ/2)."""
    u = L * np.tan(theta)
    k = st * np.tan(0.5 * theta)
    lo, hi = abs(r - a), r + a
    q = np.zeros_like(theta)
    if r < a:  # full circles up to a − r
        q += 2.0 * math.pi * neg_expm1_over(k, np.minimum(u, a - r))
    if r > 0:
        t, wt = _t_rule()
        q += overlap_integral(u, k, lo, hi, t, wt, lambda d: _alpha_delta(d, r, a))
    return q


def _e1_disc(r: float, a: float, model: PhaseModel, L: float, st: float) -> float:
    """Disc-beam E1 / (σs P0) at one radius r ≥ 0."""
    th_start = math.atan2(max(r - a, 0.0), L)
    kinks = [math.atan2(abs(r - a), L), math.atan2(r + a, L)]
    span = HALF_PI - th_start
    breaks = [th_start + span * np.concatenate([[0.0], GRADE, UNIFORM])]
    for b in kinks:
        if th_start < b < HALF_PI:
            breaks.append(b - (b - th_start) * GRADE[::2])
            breaks.append(b + (HALF_PI - b) * GRADE[::2])
    breaks.append(_model_kinks(model, _KINK_MAX_DISC))
    th, w = composite(np.clip(np.concatenate(breaks), th_start, HALF_PI))
    f = model.pdf(th) * np.cos(th) * _q_disc(th, r, a, L, st)
    return float(math.exp(-st * L) * (f @ w) / (math.pi * a * a))


def single_scattering_irradiance_depth_integral(
    r_mm: ArrayLike,
    *,
    phase: PhaseModel | str,
    depth_mm: float,
    sigma_t: float,
    sigma_s: float,
    power: float = 1.0,
    epsrel: float = 1e-13,
) -> FloatArray:
    """Reference E1(r) (pencil beam) by adaptive quadrature over the depth of the scattering point.

    E1 = σs P0 ∫₀^L p(θ) cos³θ / h² · exp(−σt [L − h + √(h² + r²)]) dh,  θ = atan(r/h),
    with scipy's QUADPACK and breakpoints at the heights where θ crosses a geometric ladder of
    angles (so a narrow forward peak is never stepped over).  Slow; for tests and checks.
    """
    from scipy.integrate import quad

    L, st, ss, P = check_medium(depth_mm, sigma_t, sigma_s, power)
    r = check_radii(r_mm, 0.0)
    model = check_phase(phase)
    out = np.empty(r.size)
    for i, r_i in enumerate(r.ravel()):
        ri = float(r_i)

        def f(h: float, ri: float = ri) -> float:
            d = math.hypot(h, ri)
            th = math.atan2(ri, h)
            return float(model.pdf(th)) * h / d**3 * math.exp(-st * (L - h + d))

        th0 = math.atan2(ri, L)
        ladder = np.geomspace(max(th0, 1e-7), HALF_PI, 60)[1:-1]
        # and the kinks of a tabulated phase, wherever they fall
        ladder = np.concatenate([ladder, _model_kinks(model, 10**9)])
        pts = ri / np.tan(ladder)
        pts = np.sort(pts[(pts > 0) & (pts < L)])
        val, _ = quad(f, 0.0, L, points=pts, epsabs=0.0, epsrel=epsrel, limit=50 * (pts.size + 1))
        out[i] = ss * P * val
    return out.reshape(r.shape)


def paper_eq6_flux(
    r_mm: ArrayLike,
    *,
    phase: PhaseModel | str,
    depth_mm: float,
    sigma_t: float,
    sigma_s: float,
    power: float = 1.0,
) -> FloatArray:
    """The paper's Eq. 6 (small-angle, thin-medium) screen flux, in our normalisation ∫p dω = 1.

    Ψ1(r) = σs P0 e^{−σt L} / r · ∫_{r/L}^{π/2} p(u) du: the paper's σs/(4π) with p_paper = 4π p,
    its argument u = |r|/z read as the scattering angle (as its Eq. 8 does), and its upper limit ∞
    cut at π/2, where light stops reaching the screen.  E1 of
    :func:`single_scattering_irradiance` tends to it when σt L → 0 and p vanishes outside small
    angles (cosθ → 1, atan(r/L) → r/L, no slant attenuation).
    """
    L, st, ss, P = check_medium(depth_mm, sigma_t, sigma_s, power)
    r = check_radii(r_mm, 0.0)
    model = check_phase(phase)
    kinks = _model_kinks(model)
    flat = r.ravel()
    u0 = np.minimum(flat / L, HALF_PI)
    out = np.empty(flat.size)
    step = max(1, _CHUNK // (unit_rule()[0].size + _KINK_ORDER * kinks.size))
    for i in range(0, flat.size, step):
        th, w = _rows_rule(u0[i : i + step], kinks)
        out[i : i + step] = np.sum(model.pdf(th) * w, axis=1)
    return (ss * P * math.exp(-st * L) * out / flat).reshape(r.shape)
