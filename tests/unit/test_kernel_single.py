"""The one K-matrix builder: the forward model and the estimators both get K from
``phasecat.pipelines.forward.kernel.annulus_kernel``, and it reproduces the two previous builders.

The previous builders (the forward model's exact ``single_scattering_kernel`` and the estimators'
``annulus_kernel`` with its ``pencil_rE1_matrix``) are kept below as private copies, input checks
left out, so that the comparison is computed, not stored.  Cases: an HG 0.9 node grid and a Mie
table's nodes, pencil beam and a 0.5 mm beam, float64; tolerance 1e-12 relative per matrix entry
(the same quadrature, summed in another order).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import lru_cache
from typing import Any

import numpy as np
import pytest
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from phasecat.pipelines import forward
from phasecat.pipelines.calibration.response import parse_screen_response
from phasecat.pipelines.extract import kernel as extract_kernel
from phasecat.pipelines.forward import annulus_kernel, single_scattering_kernel
from phasecat.pipelines.forward import kernel as forward_kernel
from phasecat.pipelines.phase import HenyeyGreenstein, MiePhase, TabulatedPhase, grid_for, phase_grid

FloatArray = NDArray[np.float64]
HALF_PI = 0.5 * math.pi
GEOM = {"depth_mm": 50.0, "sigma_t": 0.01, "sigma_s": 0.009}
EDGES = np.array([0.0, 0.2, 0.4, 1.0, 1.2, 5.0, 5.4, 20.0, 20.6, 45.0, 46.0, 80.0])
#: Entry-wise agreement with the previous builders (same quadrature rules, other summation order).
RTOL = 1e-12


# ---------------------------------------------------------------------------- previous builders


@lru_cache(maxsize=16)
@lru_cache(maxsize=16)
def _gl(m: int) -> tuple[FloatArray, FloatArray]:
    x, w = np.polynomial.legendre.leggauss(m)
    return 0.5 * (x + 1.0), 0.5 * w


def _composite(breaks: FloatArray, m: int = 12) -> tuple[FloatArray, FloatArray]:
    b = np.unique(breaks)
    x, w = _gl(m)
    lo, width = b[:-1], np.diff(b)
    keep = width > 0
    lo, width = lo[keep], width[keep]
    return (lo[:, None] + width[:, None] * x).ravel(), (width[:, None] * w).ravel()



def _neg_expm1_over(k: FloatArray, v: FloatArray) -> FloatArray:
    kv = k * v
    small = np.abs(kv) < 1e-10
    kk = np.where(small, 1.0, k)
    return np.where(small, v * (1.0 - 0.5 * kv), -np.expm1(-kv) / kk)



def _overlap_factors(delta: FloatArray, R: float, a: float) -> tuple[FloatArray, ...]:
    if R >= a:
        return 2.0 * a - delta, delta, 2.0 * (R - a) + delta, 2.0 * R + delta
    return 2.0 * R - delta, 2.0 * (a - R) + delta, delta, 2.0 * a + delta



def _overlap_integral(
    u: FloatArray, k: FloatArray, lo: float, hi: float, t: FloatArray, wt: FloatArray, weight: Any
) -> FloatArray:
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



def _lens_fraction(delta: FloatArray, R: float, a: float) -> FloatArray:
    f1, f2, f3, f4 = _overlap_factors(delta, R, a)
    phi_a = 2.0 * np.arctan2(np.sqrt(np.maximum(f1 * f3, 0.0)), np.sqrt(np.maximum(f2 * f4, 0.0)))
    phi_r = 2.0 * np.arctan2(np.sqrt(np.maximum(f1 * f2, 0.0)), np.sqrt(np.maximum(f3 * f4, 0.0)))
    area = a * a * phi_a + R * R * phi_r - 0.5 * np.sqrt(np.maximum(f1 * f2 * f3 * f4, 0.0))
    return np.asarray(np.clip(area / (math.pi * a * a), 0.0, 1.0))


def _h_edge(u: FloatArray, k: FloatArray, R: float, a: float) -> FloatArray:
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


def _old_forward_kernel(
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
    L, st, ss, P = float(depth_mm), float(sigma_t), float(sigma_s), float(power)
    a = float(beam_radius_mm)
    edges = np.asarray(r_edges_mm, dtype=np.float64).ravel()
    nodes = np.asarray(theta_nodes, dtype=np.float64).ravel()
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

_GL_THETA = np.polynomial.legendre.leggauss(4)
_GL_R = np.polynomial.legendre.leggauss(5)
_GL_D = np.polynomial.legendre.leggauss(16)



def _old_pencil_rE1_matrix(
    r_mm: np.ndarray, theta_nodes: np.ndarray, *, depth_mm: float, sigma_t: float, sigma_s: float = 1.0,
    screen_response: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    r = np.asarray(r_mm, dtype=np.float64).ravel()
    t = np.asarray(theta_nodes, dtype=np.float64)
    L = float(depth_mm)
    theta0 = np.arctan2(r, L)  # (n_r,)
    n = t.size
    x, w = _GL_THETA
    # Intervals: [t_k, t_{k+1}] for k = 0..n-2, plus the constant extension [0, t_0] (index -1).
    lo = np.concatenate([[0.0], t[:-1]])
    hi = np.concatenate([[t[0]], t[1:]])
    a = np.maximum(lo[None, :], theta0[:, None])  # (n_r, n_int)
    b = np.broadcast_to(hi[None, :], a.shape)
    length = np.clip(b - a, 0.0, None)
    th = a[..., None] + length[..., None] * (0.5 * (x + 1.0))  # (n_r, n_int, q)
    wq = length[..., None] * (0.5 * w)
    cos = np.cos(th)
    sin = np.sin(th)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = np.where(sin > 0, r[:, None, None] * cos / np.where(sin > 0, sin, 1.0), 0.0)
        path = np.where(cos > 0, L - h + h / np.where(cos > 0, cos, 1.0), np.inf)
    f = sigma_s * cos * np.exp(-sigma_t * path) * wq
    if screen_response is not None:
        f = f * np.asarray(screen_response(th), dtype=np.float64)
    f = np.where(np.isfinite(f), f, 0.0)
    G = np.zeros((r.size, n))
    # constant extension below the first node → all weight on node 0
    G[:, 0] += f[:, 0, :].sum(axis=1)
    dt = hi[1:] - lo[1:]
    frac = (th[:, 1:, :] - lo[None, 1:, None]) / dt[None, :, None]  # position within interval
    G[:, :-1] += (f[:, 1:, :] * (1.0 - frac)).sum(axis=2)
    G[:, 1:] += (f[:, 1:, :] * frac).sum(axis=2)
    return G


def _old_annulus_kernel(
    r_edges_mm: np.ndarray,
    theta_nodes: np.ndarray,
    *,
    depth_mm: float,
    sigma_t: float,
    sigma_s: float = 1.0,
    beam_radius_mm: float = 0.0,
    screen_response: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    edges = np.asarray(r_edges_mm, dtype=np.float64)
    a, b = edges[:-1], edges[1:]
    xr, wr = _GL_R
    rq = a[:, None] + (b - a)[:, None] * 0.5 * (xr + 1.0)  # (n_bins, qr)
    # weight of r·E_beam(r) dr in the annulus average
    wrq = (b - a)[:, None] * 0.5 * wr * 2.0 / (b * b - a * a)[:, None]
    rho = float(beam_radius_mm)
    if rho <= 0:
        G = _old_pencil_rE1_matrix(rq.ravel(), theta_nodes, depth_mm=depth_mm, sigma_t=sigma_t, sigma_s=sigma_s,
                               screen_response=screen_response)
        G = G.reshape(rq.shape + (G.shape[1],))
        return np.einsum("bq,bqn->bn", wrq, G)
    # Top-hat beam: E_beam(r) = 1/(πρ²) ∫ E1(d) · 2d·α(d) dd, α the half-angle of the arc inside the disk;
    # with E1(d) = g(d)/d this is 2/(πρ²) ∫ g(d) α(d) dd over d ∈ [|r − ρ|, r + ρ] (+ full circles).
    xd, wd = _GL_D
    r_flat = rq.ravel()
    d_lo = np.abs(r_flat - rho)
    d_hi = r_flat + rho
    dq = d_lo[:, None] + (d_hi - d_lo)[:, None] * 0.5 * (xd + 1.0)
    wdq = (d_hi - d_lo)[:, None] * 0.5 * wd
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
        d_in = span[:, None] * 0.5 * (xd + 1.0)
        w_in = (2.0 / (rho * rho)) * span[:, None] * 0.5 * wd
    d_all = np.concatenate([dq, d_in], axis=1)
    w_all = np.concatenate([wgt, w_in], axis=1)
    # g(d) on a fine grid, linear interpolation (g is bounded and smooth on the grid scale)
    d_max = float(d_all.max())
    step = min(float(np.min(b - a)) / 4.0, rho / 8.0, d_max / 400.0)
    n_f = int(min(max(math.ceil(d_max / step) + 1, 64), 6000))
    grid = np.linspace(0.0, d_max * (1 + 1e-9), n_f)
    Gf = _old_pencil_rE1_matrix(grid, theta_nodes, depth_mm=depth_mm, sigma_t=sigma_t, sigma_s=sigma_s,
                          screen_response=screen_response)
    pos = d_all.ravel() / (grid[1] - grid[0])
    i0 = np.clip(np.floor(pos).astype(np.int64), 0, n_f - 2)
    fr = np.clip(pos - i0, 0.0, 1.0)
    row = np.repeat(np.arange(r_flat.size), d_all.shape[1])
    wflat = (w_all * r_flat[:, None]).ravel()  # r·E_beam(r) enters the annulus average
    interp = np.zeros((r_flat.size, n_f))
    np.add.at(interp, (row, i0), wflat * (1.0 - fr))
    np.add.at(interp, (row, i0 + 1), wflat * fr)
    # annulus average over the r Gauss points
    A = (interp.reshape(rq.shape + (n_f,)) * wrq[..., None]).sum(axis=1)
    return A @ Gf


# ---------------------------------------------------------------------------- cases


def _to_half_pi(theta: np.ndarray) -> np.ndarray:
    t = theta[theta < HALF_PI]
    return np.append(t, HALF_PI)


@lru_cache(maxsize=1)
def _cases() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Node grids (radians, up to π/2) and the phase values on them (sr⁻¹)."""
    hg = HenyeyGreenstein(0.9)
    hg_nodes = _to_half_pi(phase_grid(0.9, 257))
    mie = MiePhase(1.2, 550.0, 2.0)
    grid = grid_for(mie, 257)
    table = TabulatedPhase(grid, mie.pdf(grid), source="mie d=2um m=1.2 550nm")
    mie_nodes = _to_half_pi(np.asarray(table.theta))
    return {"hg0.9": (hg_nodes, hg.pdf(hg_nodes)), "mie-table": (mie_nodes, table.pdf(mie_nodes))}


def _assert_same(new: np.ndarray, old: np.ndarray, what: str) -> None:
    assert new.shape == old.shape, what
    assert np.array_equal(new == 0, old == 0), f"{what}: zero pattern changed"
    nz = old != 0
    rel = np.abs(new[nz] / old[nz] - 1).max()
    assert rel <= RTOL, f"{what}: max entry-wise rel diff {rel:.2e}"


CASES = [(c, a) for c in ("hg0.9", "mie-table") for a in (0.0, 0.5)]


@pytest.mark.parametrize(("case", "a"), CASES)
def test_forward_kernel_matches_previous(case: str, a: float) -> None:
    nodes, p = _cases()[case]
    old = _old_forward_kernel(EDGES, nodes, **GEOM, beam_radius_mm=a)
    new = single_scattering_kernel(EDGES, nodes, **GEOM, beam_radius_mm=a)
    _assert_same(new, old, f"forward {case} a={a}")
    assert abs((new @ p) / (old @ p) - 1).max() <= RTOL


@pytest.mark.parametrize(("case", "a"), CASES)
def test_estimator_kernel_matches_previous(case: str, a: float) -> None:
    nodes, p = _cases()[case]
    old = _old_annulus_kernel(EDGES, nodes, **GEOM, beam_radius_mm=a)
    new = extract_kernel.annulus_kernel(EDGES, nodes, **GEOM, beam_radius_mm=a)
    _assert_same(new, old, f"estimators {case} a={a}")
    assert abs((new @ p) / (old @ p) - 1).max() <= RTOL


def test_estimator_kernel_with_screen_response_matches_previous() -> None:
    t, _ = parse_screen_response("1-0.3sin2")
    nodes, _ = _cases()["hg0.9"]
    for a in (0.0, 0.5):
        old = _old_annulus_kernel(EDGES, nodes, **GEOM, beam_radius_mm=a, screen_response=t)
        new = annulus_kernel(EDGES, nodes, **GEOM, beam_radius_mm=a, screen_response=t)
        _assert_same(new, old, f"estimators T(θ) a={a}")
    r = np.array([0.0, 0.3, 7.0, 60.0])
    _assert_same(forward.pencil_rE1_matrix(r, nodes, **GEOM),
                 _old_pencil_rE1_matrix(r, nodes, **GEOM), "pencil r·E1")


# ---------------------------------------------------------------------------- one builder


def test_one_builder_behind_both() -> None:
    """The estimators' names are the forward package's; the forward K is the builder's exact rule."""
    assert extract_kernel.annulus_kernel is forward_kernel.annulus_kernel is forward.annulus_kernel
    assert extract_kernel.pencil_rE1_matrix is forward_kernel.pencil_rE1_matrix
    nodes, _ = _cases()["hg0.9"]
    for a in (0.0, 0.5):
        K = single_scattering_kernel(EDGES, nodes, **GEOM, beam_radius_mm=a)
        Kb = annulus_kernel(EDGES, nodes, **GEOM, beam_radius_mm=a, quadrature="exact", below_first_node="zero")
        assert np.array_equal(K, Kb)


@pytest.mark.parametrize("a", [0.0, 0.5])
def test_the_two_rules_agree(a: float) -> None:
    """Same integrand and basis: the fixed rule is within 2e-3 of the exact one beyond the first bin,
    1e-2 in the bin the beam's edge crosses (a kink that its 5 radial points do not resolve)."""
    tol = 2e-3 if a == 0 else 1e-2
    for nodes, p in _cases().values():
        ex = annulus_kernel(EDGES, nodes, **GEOM, beam_radius_mm=a, quadrature="exact") @ p
        fx = annulus_kernel(EDGES, nodes, **GEOM, beam_radius_mm=a, quadrature="fixed") @ p
        assert np.abs(fx[1:] / ex[1:] - 1).max() < tol


def test_below_first_node_and_screen_response_in_both_rules() -> None:
    nodes = np.linspace(0.02, HALF_PI, 300)
    p = HenyeyGreenstein(0.6).pdf(nodes)
    t, _ = parse_screen_response("1-0.3sin2")
    edges = np.linspace(0.0, 30.0, 16)
    out = {}
    for q in ("exact", "fixed"):
        for below in ("constant", "zero"):
            for resp in (None, t):
                out[q, below, resp is None] = annulus_kernel(
                    edges, nodes, **GEOM, quadrature=q, below_first_node=below, screen_response=resp) @ p
    for key, v in out.items():
        other = out[("fixed" if key[0] == "exact" else "exact", *key[1:])]
        assert np.abs(v[1:] / other[1:] - 1).max() < 2e-3, key
    # holding p(θ_0) below θ_0 = 0.02 rad adds light only inside r = L·tan θ_0 ≈ 1 mm (and on its bin)
    for q in ("exact", "fixed"):
        extra = out[q, "constant", True] - out[q, "zero", True]
        assert extra[0] > 0 and np.all(extra[1:] == 0)
        assert np.all(out[q, "constant", False] < out[q, "constant", True])
    # nodes starting at 0: the choice below the first node does not matter
    n0 = np.linspace(0.0, HALF_PI, 50)
    for q in ("exact", "fixed"):
        k1 = annulus_kernel(edges, n0, **GEOM, quadrature=q, below_first_node="constant")
        k2 = annulus_kernel(edges, n0, **GEOM, quadrature=q, below_first_node="zero")
        assert np.allclose(k1, k2, rtol=1e-14, atol=0)


def test_builder_validation() -> None:
    nodes = np.linspace(0.0, 1.0, 11)
    with pytest.raises(ValueError, match="quadrature"):
        annulus_kernel([0.0, 1.0], nodes, depth_mm=10.0, sigma_t=0.1, quadrature="gauss")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="below_first_node"):
        annulus_kernel([0.0, 1.0], nodes, depth_mm=10.0, sigma_t=0.1, below_first_node="hold")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"π/2"):
        annulus_kernel([0.0, 1.0], [0.0, 2.0], depth_mm=10.0, sigma_t=0.1)
    assert not annulus_kernel([0.0, 1.0], [1.7, 2.0], depth_mm=10.0, sigma_t=0.1, quadrature="exact",
                              below_first_node="zero").any()
    # a kernel per unit σs: σs is not compared with σt here, but it is by the forward model's K
    assert annulus_kernel([0.0, 1.0], nodes, depth_mm=10.0, sigma_t=0.1, sigma_s=1.0).all()
    with pytest.raises(ValueError, match="exceeds sigma_t"):
        single_scattering_kernel([0.0, 1.0], nodes, depth_mm=10.0, sigma_t=0.1, sigma_s=1.0)
    with pytest.raises(ValueError, match="depth_mm"):
        annulus_kernel([0.0, 1.0], nodes, depth_mm=0.0, sigma_t=0.1)
    with pytest.raises(ValueError, match="screen_response"):
        annulus_kernel([0.0, 1.0], nodes, depth_mm=10.0, sigma_t=0.1, screen_response=lambda th: -th)
