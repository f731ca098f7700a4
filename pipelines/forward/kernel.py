"""The one K matrix of single scattering: annulus-averaged E1 = K @ p(θ_nodes) (docs/physics.md §2).

Both the forward model (:func:`single_scattering_kernel`, exact bin averages) and the estimators
(``phasecat.pipelines.extract``: the linear inverse and its ms correction) build the matrix that
maps phase-function values at θ nodes to the mean single-scattering irradiance of each screen
annulus with :func:`annulus_kernel`.  What the two uses share lives here once:

* the input checks (edges in mm, nodes in radians, σt and σs in mm⁻¹, beam radius in mm);
* the phase-function basis: hat functions on the nodes, p piecewise linear in θ
  (:func:`hat_basis`), below the first node either 0 or held at p(θ_0) (``below_first_node``);
* the Gauss–Legendre rules on [0, 1] and the screen's angular response T(θ) as a weight at every
  θ quadrature point.

They differ in how the two inner integrals are done, chosen by ``quadrature``:

``"exact"``
    The radial annulus integral in closed form inside the θ integral (the disc-overlap fraction of
    a finite beam by a 24-point rule per edge), θ by ``order``-point Gauss–Legendre on panels split
    at every node and every angle where a bin edge (± the beam radius) enters: exact up to rounding
    for the hat basis.  Nodes may run to π (light beyond π/2 never reaches the screen).
``"fixed"``
    The estimators' fast rule: r·E1(r) at 5 Gauss points per annulus, θ by 4 Gauss points per
    node interval starting at atan(r/L), and a finite beam by a 16-point arc-length convolution
    of r·E1 tabulated on a radial grid.  Nodes must lie in [0, π/2].  Within ~2e-3 of ``"exact"``
    for the estimators' node grids, ~5e-3 in a bin that the beam's edge crosses
    (tests/unit/test_kernel_single.py).

Units: r in mm, θ in radians, σ in mm⁻¹, p in sr⁻¹ with ∫ p dω = 1, K in power/mm² per sr⁻¹.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from .._validation import finite_number
from ._inputs import check_beam, check_medium, check_power, check_scattering, screen_weight
from ._quadrature import HALF_PI, composite, gauss_legendre, neg_expm1_over, overlap_factors, overlap_integral

__all__ = ["annulus_kernel", "hat_basis", "pencil_rE1_matrix", "single_scattering_kernel"]

FloatArray = NDArray[np.float64]
Response = Callable[[FloatArray], Any]
Quadrature = Literal["exact", "fixed"]
BelowFirstNode = Literal["constant", "zero"]

#: Points of the ``"fixed"`` rule: θ per node interval, r per annulus, arc distance per beam point.
_FIXED_THETA, _FIXED_R, _FIXED_D = 4, 5, 16
#: Points per overlap integral of a bin edge with the beam disc (``"exact"`` rule).
_EDGE_ORDER = 24


# --------------------------------------------------------------------------------------------
# shared: inputs, hat basis
# --------------------------------------------------------------------------------------------


def _strictly_increasing(name: str, values: ArrayLike) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64).ravel()
    if arr.size < 2:
        raise ValueError(f"{name} has {arr.size} values; need at least 2")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ValueError(f"{name}[{bad[0]}] = {arr[bad[0]]!r} is not finite")
    d = np.flatnonzero(np.diff(arr) <= 0)
    if d.size:
        i = int(d[0])
        raise ValueError(f"{name} must be strictly increasing: [{i}] = {arr[i]!r}, [{i + 1}] = {arr[i + 1]!r}")
    return arr


def _check_nodes(theta_nodes: ArrayLike, quadrature: str) -> FloatArray:
    nodes = _strictly_increasing("theta_nodes", theta_nodes)
    top = math.pi if quadrature == "exact" else HALF_PI
    if nodes[0] < 0 or nodes[-1] > top + 1e-12:
        span = "π" if quadrature == "exact" else "π/2 (the fixed rule integrates whole node intervals)"
        raise ValueError(f"theta_nodes must lie in [0, {span}] radians, got [{nodes[0]!r}, {nodes[-1]!r}]")
    return nodes


def _check_depth(depth_mm: Any, sigma_t: Any) -> tuple[float, float]:
    L = finite_number("depth_mm", depth_mm, "mm")
    if L <= 0:
        raise ValueError(f"depth_mm = {depth_mm!r} must be > 0 (mm)")
    st = finite_number("sigma_t", sigma_t, "mm⁻¹")
    if st < 0:
        raise ValueError(f"sigma_t = {sigma_t!r} must be ≥ 0 (mm⁻¹)")
    return L, st


class HatBasis:
    """Hat-function weights of quadrature points: point c feeds node j_c with 1 − f_c and j_c + 1 with f_c."""

    def __init__(self, j: NDArray[np.intp], frac: FloatArray, n_nodes: int) -> None:
        cols = j.size
        ones, at = np.ones(cols), np.arange(cols)
        self.frac = frac
        self.left = sp.csr_matrix((ones, (at, j)), shape=(cols, n_nodes))
        self.right = sp.csr_matrix((ones, (at, j + 1)), shape=(cols, n_nodes))

    def apply(self, f: FloatArray) -> FloatArray:
        """Σ_c f[..., c] · hat_n(θ_c) for every node n: the rows of ``f`` mapped onto the nodes."""
        return np.asarray((f * (1.0 - self.frac)) @ self.left + (f * self.frac) @ self.right)


def hat_basis(theta: ArrayLike, nodes: ArrayLike, j: ArrayLike | None = None) -> HatBasis:
    """The piecewise-linear interpolation of node values at the angles ``theta`` (radians).

    Parameters
    ----------
    theta : array_like
        Quadrature angles, radians; the last axis indexes the points (leading axes, e.g. one row per
        radius, may give each row its own angles within the same node intervals).
    nodes : array_like
        Strictly increasing node angles θ_n, radians.
    j : array_like of int, optional
        The node interval [θ_j, θ_{j+1}] of each point (last axis of ``theta``) when the caller
        knows it; None: found by search.

    Returns
    -------
    HatBasis
        Weights 1 − f on node j and f on node j + 1, f = (θ − θ_j)/(θ_{j+1} − θ_j) clipped to [0, 1]:
        below the first node all weight is on node 0 (p held at p(θ_0)), above the last on the last.
    """
    th = np.asarray(theta, dtype=np.float64)
    t = np.asarray(nodes, dtype=np.float64)
    if j is None:
        jj = np.clip(np.searchsorted(t, th, side="right") - 1, 0, t.size - 2)
    else:
        jj = np.asarray(j, dtype=np.intp)
    frac = np.clip((th - t[jj]) / (t[jj + 1] - t[jj]), 0.0, 1.0)
    return HatBasis(jj, frac, t.size)


# --------------------------------------------------------------------------------------------
# the one builder
# --------------------------------------------------------------------------------------------


def annulus_kernel(
    r_edges_mm: ArrayLike,
    theta_nodes: ArrayLike,
    *,
    depth_mm: float,
    sigma_t: float,
    sigma_s: float = 1.0,
    power: float = 1.0,
    beam_radius_mm: float = 0.0,
    screen_response: Response | None = None,
    quadrature: Quadrature = "fixed",
    below_first_node: BelowFirstNode = "constant",
    order: int = 10,
) -> FloatArray:
    """K (n_bins × n_nodes) with  mean single-scattering irradiance of annulus i  =  K @ p(theta_nodes).

    The mean is area-weighted, (1/A_i) ∫ E1 dA over r_edges_mm[i] ≤ r ≤ r_edges_mm[i + 1], for a
    beam of total power ``power`` crossing a liquid of depth L onto the screen, slant attenuation
    included.  p is the hat-function (piecewise-linear in θ) interpolant of its node values.

    Parameters
    ----------
    r_edges_mm : array_like
        Annulus edges, mm, strictly increasing, ≥ 0 (n_bins + 1 values).
    theta_nodes : array_like
        Node angles, radians, strictly increasing; in [0, π] (``"exact"``) or [0, π/2] (``"fixed"``).
        Angles beyond π/2 never reach the screen: include a node at π/2 for the whole integral.
    depth_mm : float
        Liquid depth L, mm (> 0).
    sigma_t : float
        Extinction coefficient σt, mm⁻¹ (≥ 0).
    sigma_s : float
        Scattering coefficient σs, mm⁻¹ (≥ 0): K is proportional to it; 1 gives K per unit σs, so
        σs is not compared with σt here (:func:`single_scattering_kernel` does).
    power : float
        Beam power P0; K is proportional to it.
    beam_radius_mm : float
        Radius a of a uniform (top-hat) beam disc, mm; 0 for a pencil beam.
    screen_response : callable, optional
        T(θ) of the diffusing screen (θ the incidence angle, radians, which for single scattering
        is the scattering angle; 1 at normal incidence): the light from θ is weighted by T(θ) inside
        the integral.  None: T = 1.
    quadrature : {"fixed", "exact"}
        How the θ, radial and beam integrals are done (module docstring): ``"exact"`` is the forward
        model's rule, ``"fixed"`` the estimators' faster one.  Same integrand, same basis.
    below_first_node : {"constant", "zero"}
        p below θ_0: held at p(θ_0) (the estimators' choice, so that radii inside the first node's
        radius stay defined) or 0 (the forward model's).  No difference when θ_0 = 0.
    order : int
        Gauss–Legendre points per θ panel of the ``"exact"`` rule (≥ 2); the ``"fixed"`` rule's are fixed.

    Returns
    -------
    ndarray
        K, float64, shape (n_bins, n_nodes), in power/mm² per sr⁻¹.
    """
    if quadrature not in ("exact", "fixed"):
        raise ValueError(f"quadrature = {quadrature!r} must be 'exact' or 'fixed'")
    if below_first_node not in ("constant", "zero"):
        raise ValueError(f"below_first_node = {below_first_node!r} must be 'constant' or 'zero'")
    if isinstance(order, bool) or not isinstance(order, int) or order < 2:
        raise ValueError(f"order = {order!r} must be an integer ≥ 2")
    edges = _strictly_increasing("r_edges_mm", r_edges_mm)
    if edges[0] < 0:
        raise ValueError(f"r_edges_mm[0] = {edges[0]!r} is negative (mm)")
    nodes = _check_nodes(theta_nodes, quadrature)
    L, st = _check_depth(depth_mm, sigma_t)
    ss, P, a = check_scattering(sigma_s), check_power(power), check_beam(beam_radius_mm)
    extend = below_first_node == "constant"
    if quadrature == "exact":
        return _exact_kernel(edges, nodes, L, st, ss * P, a, order, screen_response, extend)
    return _fixed_kernel(edges, nodes, L, st, ss, a, screen_response, extend) * P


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
    """The forward model's K: :func:`annulus_kernel` with the exact rule and p = 0 below the first node.

    ``r_edges_mm`` (mm) bound the annuli, ``theta_nodes`` (radians, strictly increasing, in [0, π])
    carry the hat functions; σt, σs in mm⁻¹ with σs ≤ σt (a physical medium), ``beam_radius_mm``
    the radius of a uniform beam disc (mm, 0 for a pencil).  Returns K (n_bins × n_nodes) with
    mean E1 over annulus i = K @ p(theta_nodes), power/mm², exact up to quadrature rounding.
    """
    check_medium(depth_mm, sigma_t, sigma_s, power)
    return annulus_kernel(r_edges_mm, theta_nodes, depth_mm=depth_mm, sigma_t=sigma_t, sigma_s=sigma_s,
                          power=power, beam_radius_mm=beam_radius_mm, quadrature="exact",
                          below_first_node="zero", order=order)


# --------------------------------------------------------------------------------------------
# "exact": the radial integral in closed form inside the θ integral
# --------------------------------------------------------------------------------------------


def _lens_fraction(delta: FloatArray, R: float, a: float) -> FloatArray:
    """Area of disc(centre s, radius a) ∩ disc(0, R) as a fraction of π a², s = |R − a| + δ."""
    f1, f2, f3, f4 = overlap_factors(delta, R, a)
    phi_a = 2.0 * np.arctan2(np.sqrt(np.maximum(f1 * f3, 0.0)), np.sqrt(np.maximum(f2 * f4, 0.0)))
    phi_r = 2.0 * np.arctan2(np.sqrt(np.maximum(f1 * f2, 0.0)), np.sqrt(np.maximum(f3 * f4, 0.0)))
    area = a * a * phi_a + R * R * phi_r - 0.5 * np.sqrt(np.maximum(f1 * f2 * f3 * f4, 0.0))
    return np.asarray(np.clip(area / (math.pi * a * a), 0.0, 1.0))


def _h_edge(u: FloatArray, k: FloatArray, R: float, a: float) -> FloatArray:
    """H = ∫₀^u F(s; R) e^{−k s} ds with F the fraction of the beam disc (centre s) inside radius R."""
    if R <= 0:
        return np.zeros_like(u)
    if a == 0:
        return neg_expm1_over(k, np.minimum(u, R))
    lo, hi = abs(R - a), R + a
    f0 = 1.0 if R >= a else (R / a) ** 2
    h = f0 * neg_expm1_over(k, np.minimum(u, lo))
    t, wt = gauss_legendre(_EDGE_ORDER)
    h += overlap_integral(u, k, lo, hi, math.pi * t, math.pi * wt, lambda d: _lens_fraction(d, R, a))
    return h


def _exact_kernel(
    edges: FloatArray, nodes: FloatArray, L: float, st: float, scale: float, a: float, order: int,
    response: Response | None, extend: bool,
) -> FloatArray:
    """K of the exact rule; ``scale`` = σs·P0, ``extend``: p held at p(θ_0) below θ_0."""
    n_bins, n_nodes = edges.size - 1, nodes.size
    K = np.zeros((n_bins, n_nodes))
    th_lo, th_hi = (0.0 if extend else nodes[0]), min(nodes[-1], HALF_PI)
    if th_lo >= th_hi or scale == 0:
        return K
    # E1 has kinks in θ where an annulus edge (pencil) or edge ± beam radius (disc) starts to be lit
    if a == 0:
        kinks = np.arctan2(edges, L)
    else:
        kinks = np.arctan2(np.concatenate([np.abs(edges - a), edges + a]), L)
    breaks = np.concatenate([[th_lo], nodes, kinks, [th_hi]])
    breaks = breaks[(breaks >= th_lo) & (breaks <= th_hi)]
    th, w = composite(breaks, order)
    hat = hat_basis(th, nodes)
    u = L * np.tan(th)
    k = st * np.tan(0.5 * th)
    wc = w * np.cos(th)
    if response is not None:
        wc = wc * screen_weight(response, th)
    area = math.pi * (edges[1:] ** 2 - edges[:-1] ** 2)
    pref = 2.0 * math.pi * scale * math.exp(-st * L) / area
    h_prev = _h_edge(u, k, float(edges[0]), a)
    for i in range(n_bins):
        h_next = _h_edge(u, k, float(edges[i + 1]), a)
        K[i] = pref[i] * hat.apply((h_next - h_prev) * wc)
        h_prev = h_next
    return K


# --------------------------------------------------------------------------------------------
# "fixed": Gauss points in r and per node interval in θ
# --------------------------------------------------------------------------------------------


def pencil_rE1_matrix(
    r_mm: ArrayLike, theta_nodes: ArrayLike, *, depth_mm: float, sigma_t: float, sigma_s: float = 1.0,
    screen_response: Response | None = None, below_first_node: BelowFirstNode = "constant",
) -> FloatArray:
    """G with r·E1(r) = G @ p(theta_nodes) for a unit-power pencil beam, by the ``"fixed"`` θ rule.

    Parameters
    ----------
    r_mm : array_like
        Screen radii, mm (≥ 0).
    theta_nodes : array_like
        Hat-function nodes, radians, strictly increasing in [0, π/2].
    depth_mm : float
        Liquid depth L, mm.
    sigma_t, sigma_s : float
        Extinction and scattering coefficients, mm⁻¹.
    screen_response : callable, optional
        T(θ) of the diffusing screen (θ = incidence angle, radians; 1 at normal incidence).
    below_first_node : {"constant", "zero"}
        p below θ_0 held at p(θ_0) or 0 (as in :func:`annulus_kernel`).

    Returns
    -------
    ndarray
        G, shape (n_r, n_nodes), in mm⁻¹ per sr⁻¹ (r·E1 is power/mm per unit P0).
    """
    r = np.asarray(r_mm, dtype=np.float64).ravel()
    nodes = _check_nodes(theta_nodes, "fixed")
    L, st = _check_depth(depth_mm, sigma_t)
    if np.any(r < 0) or not np.all(np.isfinite(r)):
        raise ValueError("r_mm must be finite and ≥ 0 (mm)")
    return _pencil_g(r, nodes, L, st, check_scattering(sigma_s), screen_response, below_first_node == "constant")


def _pencil_g(
    r: FloatArray, t: FloatArray, L: float, sigma_t: float, sigma_s: float, response: Response | None,
    extend: bool,
) -> FloatArray:
    """r·E1(r) = G @ p: 4 Gauss points per node interval from atan(r/L) up (the constant extension
    below the first node is interval 0 of the layout, fed wholly to node 0)."""
    theta0 = np.arctan2(r, L)  # (n_r,)
    x, w = gauss_legendre(_FIXED_THETA)
    # Intervals: the constant extension [0, t_0] (index 0), then [t_k, t_{k+1}] for k = 0..n-2
    lo = np.concatenate([[0.0], t[:-1]])
    hi = np.concatenate([[t[0]], t[1:]])
    if not extend:
        hi[0] = 0.0  # an empty extension: p = 0 below the first node
    a = np.maximum(lo[None, :], theta0[:, None])  # (n_r, n_int)
    b = np.broadcast_to(hi[None, :], a.shape)
    length = np.clip(b - a, 0.0, None)
    th = a[..., None] + length[..., None] * x  # (n_r, n_int, q)
    wq = length[..., None] * w
    cos = np.cos(th)
    sin = np.sin(th)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = np.where(sin > 0, r[:, None, None] * cos / np.where(sin > 0, sin, 1.0), 0.0)
        path = np.where(cos > 0, L - h + h / np.where(cos > 0, cos, 1.0), np.inf)
    f = sigma_s * cos * np.exp(-sigma_t * path) * wq
    if response is not None:
        f = f * screen_weight(response, th)
    f = np.where(np.isfinite(f), f, 0.0).reshape(r.size, -1)
    # interval m feeds nodes m − 1 and m (the extension, m = 0, only node 0)
    j = np.repeat(np.maximum(np.arange(t.size) - 1, 0), x.size)
    hat = hat_basis(th.reshape(r.size, -1), t, j)
    hat.frac[:, : x.size] = 0.0
    return hat.apply(f)


def _fixed_kernel(
    edges: FloatArray, nodes: FloatArray, L: float, st: float, ss: float, rho: float,
    response: Response | None, extend: bool,
) -> FloatArray:
    """K of the fixed rule for unit beam power: r·E at 5 Gauss points per annulus, a beam of radius
    ρ by arc-length convolution of r·E1 tabulated on a radial grid."""
    a, b = edges[:-1], edges[1:]
    xr, wr = gauss_legendre(_FIXED_R)
    rq = a[:, None] + (b - a)[:, None] * xr  # (n_bins, qr)
    # weight of r·E_beam(r) dr in the annulus average
    wrq = (b - a)[:, None] * wr * 2.0 / (b * b - a * a)[:, None]
    if rho <= 0:
        G = _pencil_g(rq.ravel(), nodes, L, st, ss, response, extend)
        G = G.reshape(rq.shape + (G.shape[1],))
        return np.asarray(np.einsum("bq,bqn->bn", wrq, G))
    interp, grid = _beam_weights(rq.ravel(), rho, float(np.min(b - a)))
    Gf = _pencil_g(grid, nodes, L, st, ss, response, extend)
    # annulus average over the r Gauss points
    A = (interp.reshape(rq.shape + (grid.size,)) * wrq[..., None]).sum(axis=1)
    return np.asarray(A @ Gf)


def _beam_weights(r_flat: FloatArray, rho: float, min_width: float) -> tuple[FloatArray, FloatArray]:
    """Weights W (n_r × n_grid) and the uniform grid of d (mm) with r·E_beam(r) = W @ g(grid), g = d·E1(d).

    Top-hat beam: E_beam(r) = 1/(πρ²) ∫ E1(d) · 2d·α(d) dd, α the half-angle of the arc inside the
    disk; with E1(d) = g(d)/d this is 2/(πρ²) ∫ g(d) α(d) dd over d ∈ [|r − ρ|, r + ρ] (+ full
    circles), and g is interpolated linearly on the grid (bounded and smooth on the grid scale).
    """
    xd, wd = gauss_legendre(_FIXED_D)
    d_lo = np.abs(r_flat - rho)
    d_hi = r_flat + rho
    dq = d_lo[:, None] + (d_hi - d_lo)[:, None] * xd
    wdq = (d_hi - d_lo)[:, None] * wd
    with np.errstate(divide="ignore", invalid="ignore"):
        cosa = (dq * dq + r_flat[:, None] ** 2 - rho * rho) / (2.0 * dq * r_flat[:, None])
    alpha = np.arccos(np.clip(np.nan_to_num(cosa, nan=1.0), -1.0, 1.0))
    wgt = 2.0 / (math.pi * rho * rho) * alpha * wdq
    # full circles d < ρ − r when the point lies inside the beam: α = π
    inside = r_flat < rho
    d_in = np.zeros((r_flat.size, xd.size))
    w_in = np.zeros_like(d_in)
    if np.any(inside):
        span = np.where(inside, rho - r_flat, 0.0)
        d_in = span[:, None] * xd
        w_in = (2.0 / (rho * rho)) * span[:, None] * wd
    d_all = np.concatenate([dq, d_in], axis=1)
    w_all = np.concatenate([wgt, w_in], axis=1)
    d_max = float(d_all.max())
    step = min(min_width / 4.0, rho / 8.0, d_max / 400.0)
    n_f = int(min(max(math.ceil(d_max / step) + 1, 64), 6000))
    grid = np.linspace(0.0, d_max * (1 + 1e-9), n_f)
    pos = d_all.ravel() / (grid[1] - grid[0])
    i0 = np.clip(np.floor(pos).astype(np.int64), 0, n_f - 2)
    fr = np.clip(pos - i0, 0.0, 1.0)
    row = np.repeat(np.arange(r_flat.size), d_all.shape[1])
    wflat = (w_all * r_flat[:, None]).ravel()  # r·E_beam(r) enters the annulus average
    interp = np.zeros((r_flat.size, n_f))
    np.add.at(interp, (row, i0), wflat * (1.0 - fr))
    np.add.at(interp, (row, i0 + 1), wflat * fr)
    return interp, grid
