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
depth to ~1e-12 (tests/test_forward.py; ``python -m bench.accuracy_report``).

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

from ._validation import finite_number
from .phase import PhaseModel, TabulatedPhase, coerce_phase

__all__ = [
    "paper_eq6_flux",
    "single_scattering_irradiance",
    "single_scattering_irradiance_depth_integral",
    "single_scattering_kernel",
    "unscattered_power",
]

FloatArray = NDArray[np.float64]
HALF_PI = 0.5 * math.pi

#: Gauss–Legendre points per θ panel of the E1 quadrature.
_ORDER = 12
#: Geometric grading of the θ panels away from the lower limit (fraction of the range).
_GRADE = np.geomspace(1e-9, 1.0, 46)
#: Uniform θ panels added to the graded ones (resolve Mie ripples at large angles).
_UNIFORM = np.linspace(0.0, 1.0, 33)
#: Elements per vectorised chunk (memory bound).
_CHUNK = 1_500_000


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------


_num = finite_number


def _medium(depth_mm: Any, sigma_t: Any, sigma_s: Any | None, power: Any) -> tuple[float, float, float, float]:
    L = _num("depth_mm", depth_mm, "mm")
    if L <= 0:
        raise ValueError(f"depth_mm = {depth_mm!r} must be > 0 (mm)")
    st = _num("sigma_t", sigma_t, "mm⁻¹")
    if st < 0:
        raise ValueError(f"sigma_t = {sigma_t!r} must be ≥ 0 (mm⁻¹)")
    ss = 0.0
    if sigma_s is not None:
        ss = _num("sigma_s", sigma_s, "mm⁻¹")
        if ss < 0:
            raise ValueError(f"sigma_s = {sigma_s!r} must be ≥ 0 (mm⁻¹)")
        if ss > st * (1.0 + 1e-12):
            raise ValueError(f"sigma_s = {sigma_s!r} mm⁻¹ exceeds sigma_t = {sigma_t!r} mm⁻¹ (albedo > 1)")
    P = _num("power", power, "beam power")
    if P < 0:
        raise ValueError(f"power = {power!r} must be ≥ 0")
    return L, st, ss, P


def _radii(r_mm: ArrayLike, beam_radius: float) -> FloatArray:
    r = np.asarray(r_mm, dtype=np.float64)
    bad = ~np.isfinite(r)
    if np.any(bad):
        raise ValueError(f"r_mm contains a non-finite value ({r[bad].ravel()[0]!r})")
    if r.size and r.min() < 0:
        raise ValueError(f"r_mm = {r.min()!r} is negative (mm); r is a distance from the beam axis")
    if beam_radius == 0 and r.size and r.min() == 0:
        raise ValueError("r_mm contains 0: the pencil-beam E1 diverges like 1/r on the axis; "
                         "give beam_radius_mm > 0 or use single_scattering_kernel for bin averages")
    return r


def _beam(beam_radius_mm: Any) -> float:
    a = _num("beam_radius_mm", beam_radius_mm, "mm")
    if a < 0:
        raise ValueError(f"beam_radius_mm = {beam_radius_mm!r} must be ≥ 0 (mm)")
    return a


def _phase(phase: Any) -> PhaseModel:
    return coerce_phase(phase)


@lru_cache(maxsize=16)
def _gl(m: int) -> tuple[FloatArray, FloatArray]:
    """Gauss–Legendre nodes and weights on [0, 1]."""
    x, w = np.polynomial.legendre.leggauss(m)
    return 0.5 * (x + 1.0), 0.5 * w


def _composite(breaks: FloatArray, m: int = _ORDER) -> tuple[FloatArray, FloatArray]:
    """Nodes and weights of m-point Gauss–Legendre on each panel of sorted ``breaks``."""
    b = np.unique(breaks)
    x, w = _gl(m)
    lo, width = b[:-1], np.diff(b)
    keep = width > 0
    lo, width = lo[keep], width[keep]
    return (lo[:, None] + width[:, None] * x).ravel(), (width[:, None] * w).ravel()


@lru_cache(maxsize=1)
def _unit_rule() -> tuple[FloatArray, FloatArray]:
    return _composite(np.concatenate([[0.0], _GRADE, _UNIFORM]))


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
        t = np.asarray(self.response(th), dtype=np.float64)
        if t.shape != th.shape or not np.all(np.isfinite(t)) or np.any(t < 0):
            raise ValueError("screen_response must return finite values ≥ 0 of the shape of θ")
        return np.asarray(self.base.pdf(th), dtype=np.float64) * t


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
        tau, omega = _unit_rule()
        return lo[:, None] + span[:, None] * tau[None, :], span[:, None] * omega[None, :]
    unit = np.unique(np.concatenate([[0.0], _GRADE, _UNIFORM]))
    b = np.concatenate([lo[:, None] + span[:, None] * unit[None, :],
                        np.clip(kinks[None, :], lo[:, None], HALF_PI)], axis=1)
    b.sort(axis=1)
    x, w = _gl(_KINK_ORDER)
    width = np.diff(b, axis=1)
    th = (b[:, :-1, None] + width[..., None] * x).reshape(lo.size, -1)
    return th, (width[..., None] * w).reshape(lo.size, -1)


def _neg_expm1_over(k: FloatArray, v: FloatArray) -> FloatArray:
    """∫₀^v e^{−k s} ds = −expm1(−k v)/k, exact as k → 0."""
    kv = k * v
    small = np.abs(kv) < 1e-10
    kk = np.where(small, 1.0, k)
    return np.where(small, v * (1.0 - 0.5 * kv), -np.expm1(-kv) / kk)


# --------------------------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------------------------


def unscattered_power(*, depth_mm: float, sigma_t: float, power: float = 1.0) -> float:
    """Power of the unscattered beam at the screen: P0 · exp(−σt L)."""
    L, st, _, P = _medium(depth_mm, sigma_t, None, power)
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
    L, st, ss, P = _medium(depth_mm, sigma_t, sigma_s, power)
    a = _beam(beam_radius_mm)
    r = _radii(r_mm, a)
    model: Any = _phase(phase)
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
    step = max(1, _CHUNK // (_unit_rule()[0].size + _KINK_ORDER * kinks.size))
    for i in range(0, r.size, step):
        rr = r[i : i + step]
        th, w = _rows_rule(np.arctan2(rr, L), kinks)
        f = model.pdf(th) * np.cos(th) * np.exp(-st * (L + rr[:, None] * np.tan(0.5 * th)))
        out[i : i + step] = np.sum(f * w, axis=1) / rr
    return out


def _overlap_factors(delta: FloatArray, R: float, a: float) -> tuple[FloatArray, ...]:
    """(a + R − s, s + a − R, s + R − a, s + a + R) for s = |R − a| + δ, free of cancellation.

    These are the factors of the two-circle geometry (circle of radius a centred at distance s
    from the centre of a circle of radius R); forming them from δ keeps full precision when
    R ≫ a, where 1 − cos of the overlap angles is ~(a/R)².
    """
    if R >= a:
        return 2.0 * a - delta, delta, 2.0 * (R - a) + delta, 2.0 * R + delta
    return 2.0 * R - delta, 2.0 * (a - R) + delta, delta, 2.0 * a + delta


def _alpha_delta(delta: FloatArray, r: float, a: float) -> FloatArray:
    """Angle α (0 … 2π) of the circle of radius s = |r − a| + δ about the beam axis that lies
    inside the disc of radius a centred at distance r: 2·acos((s² + r² − a²)/(2rs)), stably."""
    f1, f2, f3, f4 = _overlap_factors(delta, r, a)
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
    return _composite(math.pi * np.concatenate([[0.0], np.geomspace(1e-4, 1.0, 9)]), 8)


def _q_disc(theta: FloatArray, r: float, a: float, L: float, st: float) -> FloatArray:
    """Q(θ) = ∫₀^{min(r+a, L tanθ)} α(s) e^{−k s} ds, k = σt tan(θ/2)."""
    u = L * np.tan(theta)
    k = st * np.tan(0.5 * theta)
    lo, hi = abs(r - a), r + a
    q = np.zeros_like(theta)
    if r < a:  # full circles up to a − r
        q += 2.0 * math.pi * _neg_expm1_over(k, np.minimum(u, a - r))
    if r > 0:
        t, wt = _t_rule()
        q += _overlap_integral(u, k, lo, hi, t, wt, lambda d: _alpha_delta(d, r, a))
    return q


def _overlap_integral(
    u: FloatArray, k: FloatArray, lo: float, hi: float, t: FloatArray, wt: FloatArray, weight: Any
) -> FloatArray:
    """∫_lo^{min(u, hi)} weight(s − lo) e^{−k s} ds (0 where u ≤ lo), by s = lo + (v − lo)(1 − cos t)/2.

    Where u ≥ hi the nodes do not depend on u: the weight function is evaluated once for all θ.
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


def _e1_disc(r: float, a: float, model: PhaseModel, L: float, st: float) -> float:
    """Disc-beam E1 / (σs P0) at one radius r ≥ 0."""
    th_start = math.atan2(max(r - a, 0.0), L)
    kinks = [math.atan2(abs(r - a), L), math.atan2(r + a, L)]
    span = HALF_PI - th_start
    breaks = [th_start + span * np.concatenate([[0.0], _GRADE, _UNIFORM])]
    for b in kinks:
        if th_start < b < HALF_PI:
            breaks.append(b - (b - th_start) * _GRADE[::2])
            breaks.append(b + (HALF_PI - b) * _GRADE[::2])
    breaks.append(_model_kinks(model, _KINK_MAX_DISC))
    th, w = _composite(np.clip(np.concatenate(breaks), th_start, HALF_PI))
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

    L, st, ss, P = _medium(depth_mm, sigma_t, sigma_s, power)
    r = _radii(r_mm, 0.0)
    model = _phase(phase)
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
    L, st, ss, P = _medium(depth_mm, sigma_t, sigma_s, power)
    r = _radii(r_mm, 0.0)
    model = _phase(phase)
    kinks = _model_kinks(model)
    flat = r.ravel()
    u0 = np.minimum(flat / L, HALF_PI)
    out = np.empty(flat.size)
    step = max(1, _CHUNK // (_unit_rule()[0].size + _KINK_ORDER * kinks.size))
    for i in range(0, flat.size, step):
        th, w = _rows_rule(u0[i : i + step], kinks)
        out[i : i + step] = np.sum(model.pdf(th) * w, axis=1)
    return (ss * P * math.exp(-st * L) * out / flat).reshape(r.shape)


# --------------------------------------------------------------------------------------------
# linear kernel for the inverse estimator
# --------------------------------------------------------------------------------------------


def _lens_fraction(delta: FloatArray, R: float, a: float) -> FloatArray:
    """Area of disc(centre s, radius a) ∩ disc(0, R) as a fraction of π a², s = |R − a| + δ."""
    f1, f2, f3, f4 = _overlap_factors(delta, R, a)
    phi_a = 2.0 * np.arctan2(np.sqrt(np.maximum(f1 * f3, 0.0)), np.sqrt(np.maximum(f2 * f4, 0.0)))
    phi_r = 2.0 * np.arctan2(np.sqrt(np.maximum(f1 * f2, 0.0)), np.sqrt(np.maximum(f3 * f4, 0.0)))
    area = a * a * phi_a + R * R * phi_r - 0.5 * np.sqrt(np.maximum(f1 * f2 * f3 * f4, 0.0))
    return np.asarray(np.clip(area / (math.pi * a * a), 0.0, 1.0))


def _h_edge(u: FloatArray, k: FloatArray, R: float, a: float) -> FloatArray:
    """H = ∫₀^u F(s; R) e^{−k s} ds with F the fraction of the beam disc (centre s) inside radius R."""
    if R <= 0:
        return np.zeros_like(u)
    if a == 0:
        return _neg_expm1_over(k, np.minimum(u, R))
    lo, hi = abs(R - a), R + a
    f0 = 1.0 if R >= a else (R / a) ** 2
    h = f0 * _neg_expm1_over(k, np.minimum(u, lo))
    t, wt = _gl(24)
    h += _overlap_integral(u, k, lo, hi, math.pi * t, math.pi * wt, lambda d: _lens_fraction(d, R, a))
    return h


def single_scattering_kernel(
    r_edges_mm: ArrayLike,
    theta_nodes: ArrayLike,
    *,
    depth_mm: float,
    sigma_t: float,
    sigma_s: float,
    power: float = 1.0,
    beam_radius_mm: float = 0.0,
    order: int = 10,
) -> FloatArray:
    """Matrix K (n_bins × n_nodes) with  mean of E1 over annulus i  =  K @ p(theta_nodes).

    ``r_edges_mm`` (n_bins + 1, strictly increasing, ≥ 0, mm) bound the annuli; the average is
    area-weighted, (1/A_i) ∫ E1 dA.  p is the piecewise-linear interpolant in θ of its values at
    ``theta_nodes`` (strictly increasing, radians; hat-function basis), zero outside them; angles
    beyond π/2 never reach the screen, so include nodes up to π/2 to represent the whole integral.
    Exact up to quadrature: the radial bin integral is done in closed form inside the θ integral
    (pencil beam) or with the disc-overlap weights (``beam_radius_mm`` > 0), slant attenuation
    included, and θ is integrated by ``order``-point Gauss–Legendre on panels split at every node
    and every angle where a bin edge (± the beam radius) enters.
    """
    import scipy.sparse as sp

    L, st, ss, P = _medium(depth_mm, sigma_t, sigma_s, power)
    a = _beam(beam_radius_mm)
    edges = np.asarray(r_edges_mm, dtype=np.float64).ravel()
    nodes = np.asarray(theta_nodes, dtype=np.float64).ravel()
    for nm, arr in (("r_edges_mm", edges), ("theta_nodes", nodes)):
        if arr.size < 2:
            raise ValueError(f"{nm} has {arr.size} values; need at least 2")
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise ValueError(f"{nm}[{bad[0]}] = {arr[bad[0]]!r} is not finite")
        d = np.flatnonzero(np.diff(arr) <= 0)
        if d.size:
            i = int(d[0])
            raise ValueError(f"{nm} must be strictly increasing: [{i}] = {arr[i]!r}, [{i + 1}] = {arr[i + 1]!r}")
    if edges[0] < 0:
        raise ValueError(f"r_edges_mm[0] = {edges[0]!r} is negative (mm)")
    if nodes[0] < 0 or nodes[-1] > math.pi + 1e-12:
        raise ValueError(f"theta_nodes must lie in [0, π] radians, got [{nodes[0]!r}, {nodes[-1]!r}]")
    if isinstance(order, bool) or not isinstance(order, int) or order < 2:
        raise ValueError(f"order = {order!r} must be an integer ≥ 2")
    n_bins, n_nodes = edges.size - 1, nodes.size
    K = np.zeros((n_bins, n_nodes))
    th_lo, th_hi = nodes[0], min(nodes[-1], HALF_PI)
    if th_lo >= th_hi or ss == 0 or P == 0:
        return K
    if a == 0:
        kinks = np.arctan2(edges, L)
    else:
        kinks = np.arctan2(np.concatenate([np.abs(edges - a), edges + a]), L)
    breaks = np.concatenate([nodes, kinks, [th_hi]])
    breaks = breaks[(breaks >= th_lo) & (breaks <= th_hi)]
    th, w = _composite(breaks, order)
    # hat-function weights: each quadrature point lies inside one node interval
    j = np.clip(np.searchsorted(nodes, th, side="right") - 1, 0, n_nodes - 2)
    frac = (th - nodes[j]) / (nodes[j + 1] - nodes[j])
    rows = np.concatenate([np.arange(th.size)] * 2)
    cols = np.concatenate([j, j + 1])
    hat = sp.csr_matrix((np.concatenate([1.0 - frac, frac]), (rows, cols)), shape=(th.size, n_nodes))
    u = L * np.tan(th)
    k = st * np.tan(0.5 * th)
    wc = w * np.cos(th)
    area = math.pi * (edges[1:] ** 2 - edges[:-1] ** 2)
    pref = 2.0 * math.pi * ss * P * math.exp(-st * L) / area
    h_prev = _h_edge(u, k, float(edges[0]), a)
    for i in range(n_bins):
        h_next = _h_edge(u, k, float(edges[i + 1]), a)
        g = (h_next - h_prev) * wc
        K[i] = pref[i] * (hat.T @ g)
        h_prev = h_next
    return K
