"""Exact single-scattering forward model: E1(r), finite beam, Eq. 6 limit, the inversion kernel."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from scipy.integrate import quad

from phasecat.pipelines.forward import (
    paper_eq6_flux,
    single_scattering_irradiance,
    single_scattering_irradiance_depth_integral,
    single_scattering_kernel,
    unscattered_power,
)
from phasecat.pipelines.forward.single import _alpha
from phasecat.pipelines.phase import HenyeyGreenstein, MiePhase, PhaseModel, TwoLobeHG, phase_grid

L = 50.0  # mm
SIGMA_T = 0.5 / L  # σt L = 0.5
SIGMA_S = 0.8 * SIGMA_T
RADII = np.array([0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0])  # mm
E1_RTOL = 1e-8
GEOM: dict[str, Any] = {"depth_mm": L, "sigma_t": SIGMA_T, "sigma_s": SIGMA_S}


PHASES: dict[str, PhaseModel] = {
    "hg0.9": HenyeyGreenstein(0.9),
    "hg0.999": HenyeyGreenstein(0.999),
    "2hg": TwoLobeHG(0.85, 0.95, -0.3),
    "mie": MiePhase(1.2, 550.0, 1.0),
    "mie-lognormal": MiePhase(1.1, 460.0, 1.0, sigma_ln=0.3),
    # a coarse table: its interpolant has kinks at the nodes, which both quadratures must respect
    "table-181": HenyeyGreenstein(0.9).to_table(phase_grid(0.9, 181)),
}


@pytest.mark.parametrize("key", sorted(PHASES))
def test_e1_matches_depth_integral(key: str) -> None:
    phase = PHASES[key]
    e1 = single_scattering_irradiance(RADII, phase=phase, **GEOM, power=2.5)
    ref = single_scattering_irradiance_depth_integral(RADII, phase=phase, **GEOM, power=2.5)
    rel = np.abs(e1 / ref - 1.0)
    assert np.all(e1 > 0)
    assert rel.max() < E1_RTOL, f"{key}: max |E1/E1_depth − 1| = {rel.max():.2e} at r = {RADII[rel.argmax()]} mm"


def test_e1_is_vectorised_and_accepts_specs() -> None:
    r = np.geomspace(0.05, 200.0, 24).reshape(4, 6)
    e = single_scattering_irradiance(r, phase="hg:0.9", **GEOM)
    assert e.shape == (4, 6)
    flat = single_scattering_irradiance(r.ravel(), phase=HenyeyGreenstein(0.9), **GEOM)
    np.testing.assert_array_equal(e.ravel(), flat)
    assert np.all(np.diff(flat) < 0), "E1 of a forward-peaked phase falls with r"
    scalar = single_scattering_irradiance(3.0, phase="hg:0.9", **GEOM)
    assert scalar.shape == ()
    assert float(scalar) == float(single_scattering_irradiance([3.0], phase="hg:0.9", **GEOM)[0])


def test_e1_scaling_and_extremes() -> None:
    hg = HenyeyGreenstein(0.9)
    base = single_scattering_irradiance(RADII, phase=hg, **GEOM)
    np.testing.assert_allclose(single_scattering_irradiance(RADII, phase=hg, **GEOM, power=3.0), 3 * base, rtol=1e-15)
    assert np.all(single_scattering_irradiance(RADII, phase=hg, depth_mm=L, sigma_t=0.1, sigma_s=0.0) == 0)
    # σt L from 1e-4 to 50 stays finite and positive (docs/physics.md §6)
    for stl in (1e-4, 50.0):
        e = single_scattering_irradiance(RADII, phase=hg, depth_mm=L, sigma_t=stl / L, sigma_s=stl / L)
        assert np.all(np.isfinite(e)) and np.all(e > 0)
    # no attenuation at all is allowed
    e0 = single_scattering_irradiance(RADII, phase=hg, depth_mm=L, sigma_t=0.0, sigma_s=0.0)
    assert np.all(e0 == 0)


def test_unscattered_power() -> None:
    assert unscattered_power(depth_mm=L, sigma_t=SIGMA_T, power=2.0) == pytest.approx(2.0 * math.exp(-0.5), rel=1e-15)
    assert unscattered_power(depth_mm=L, sigma_t=0.0) == 1.0


# ---------------------------------------------------------------------------- the paper's Eq. 6


def test_thin_small_angle_limit_is_paper_eq6() -> None:
    """σt L = 1e-4, g = 0.999: E1 → Ψ1 of Eq. 6 as r/L → 0; tolerance 1e-4 at r/L = 1e-3, 1e-3 at 1e-2."""
    thin = {"depth_mm": L, "sigma_t": 1e-4 / L, "sigma_s": 1e-4 / L}
    hg = HenyeyGreenstein(0.999)
    frac = np.array([1e-3, 3e-3, 1e-2, 3e-2])
    r = frac * L
    ratio = single_scattering_irradiance(r, phase=hg, **thin) / paper_eq6_flux(r, phase=hg, **thin)
    err = np.abs(ratio - 1.0)
    assert err[0] < 1e-4 and err[2] < 1e-3, f"|E1/Ψ1 − 1| = {err} at r/L = {frac}"
    assert np.all(np.diff(err) > 0), "the deviation must vanish as r/L → 0"


def test_exact_model_differs_from_eq6_where_it_should() -> None:
    # σt L = 0.5, g = 0.9, r/L = 0.1: cosθ and slant attenuation matter at the 4 % level
    hg = HenyeyGreenstein(0.9)
    r = np.array([0.1 * L])
    ratio = single_scattering_irradiance(r, phase=hg, **GEOM) / paper_eq6_flux(r, phase=hg, **GEOM)
    assert ratio[0] < 0.97


# ---------------------------------------------------------------------------- finite beam


def _disc_reference(r: float, a: float, phase) -> float:
    """(1/πa²) ∫ s E1(s) α(s) ds, integrated in the original order with QUADPACK."""

    def f(s: float) -> float:
        e = single_scattering_irradiance(np.array([s]), phase=phase, **GEOM)[0]
        return float(s * e * _alpha(np.array([s]), r, a)[0])

    pts = sorted({p for p in [abs(r - a), *np.geomspace(1e-6, r + a, 25)] if 0 < p < r + a})
    return quad(f, 0.0, r + a, points=pts, limit=400, epsabs=0, epsrel=1e-11)[0] / (math.pi * a * a)


def test_finite_beam_matches_direct_convolution() -> None:
    a = 0.5
    hg = HenyeyGreenstein(0.99)
    rs = np.array([0.0, 0.2, 0.4999, 0.5, 0.5001, 1.0, 4.0])
    e = single_scattering_irradiance(rs, phase=hg, **GEOM, beam_radius_mm=a)
    for r, v in zip(rs, e, strict=True):
        ref = _disc_reference(float(r), a, hg)
        assert abs(v / ref - 1) < 1e-8, f"disc beam at r = {r}: {v!r} vs {ref!r}"


def test_finite_beam_far_field_and_2d_quadrature() -> None:
    a = 0.3
    hg = HenyeyGreenstein(0.9)
    # 2-D Gauss–Legendre over the disc around a point well outside it
    x, w = np.polynomial.legendre.leggauss(48)
    rho, wr = 0.5 * a * (x + 1), 0.5 * a * w
    phi, wp = math.pi * (x + 1), math.pi * w
    for r in (2.0, 15.0):
        R, P = np.meshgrid(rho, phi, indexing="ij")
        d = np.sqrt(r * r + R * R + 2 * r * R * np.cos(P))
        e1 = single_scattering_irradiance(d.ravel(), phase=hg, **GEOM).reshape(d.shape)
        ref = float((e1 * R * wr[:, None] * wp[None, :]).sum() / (math.pi * a * a))
        got = float(single_scattering_irradiance([r], phase=hg, **GEOM, beam_radius_mm=a)[0])
        assert abs(got / ref - 1) < 1e-9, f"r = {r}: {got!r} vs {ref!r}"
    # a tiny beam is a pencil beam
    tiny = single_scattering_irradiance(RADII, phase=hg, **GEOM, beam_radius_mm=1e-4)
    pencil = single_scattering_irradiance(RADII, phase=hg, **GEOM)
    assert np.abs(tiny / pencil - 1).max() < 1e-5


# ---------------------------------------------------------------------------- kernel


def _bin_average(edges: np.ndarray, phase, a: float) -> np.ndarray:
    """(2/(r₁² − r₀²)) ∫ E1(r) r dr per annulus, by Gauss–Legendre in r (graded in the first bin)."""
    x, w = np.polynomial.legendre.leggauss(32)
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sub = np.unique(np.concatenate([[lo, hi], np.geomspace(1e-5, hi, 10) if lo == 0 else []]))
        if a > 0 and lo < a < hi:  # E has a kink where the disc edge crosses the axis
            grade = np.geomspace(1e-6, 1.0, 8)
            sub = np.unique(np.concatenate([sub, a - (a - lo) * grade, a + (hi - a) * grade]))
        tot = 0.0
        for s0, s1 in zip(sub[:-1], sub[1:], strict=True):
            rr = 0.5 * (x + 1) * (s1 - s0) + s0
            e = single_scattering_irradiance(rr, phase=phase, **GEOM, beam_radius_mm=a)
            tot += float(np.sum(e * rr * w) * 0.5 * (s1 - s0))
        out.append(2 * tot / (hi * hi - lo * lo))
    return np.array(out)


@pytest.mark.parametrize("a", [0.0, 0.5])
def test_kernel_reproduces_bin_averaged_e1(a: float) -> None:
    """Smooth phase (HG 0.7) on 1201 θ nodes: hat interpolation error ~h² ≈ 2e-6; tolerance 1e-5."""
    hg = HenyeyGreenstein(0.7)
    nodes = np.linspace(0.0, math.pi / 2, 1201)
    edges = np.concatenate([[0.0], np.geomspace(0.05, 80.0, 16)])
    K = single_scattering_kernel(edges, nodes, **GEOM, beam_radius_mm=a)
    assert K.shape == (16, 1201)
    assert np.all(K >= 0)
    pred = K @ hg.pdf(nodes)
    ref = _bin_average(edges, hg, a)
    rel = np.abs(pred / ref - 1)
    assert rel.max() < 1e-5, f"beam {a} mm: max rel error {rel.max():.2e} in bin {rel.argmax()}"


def test_kernel_is_exact_for_piecewise_linear_phase() -> None:
    """A phase that IS piecewise linear on the nodes: K must be exact, beyond the smooth-case h² error."""
    nodes = np.linspace(0.0, math.pi / 2, 41)
    vals = HenyeyGreenstein(0.6).pdf(nodes)
    edges = np.array([0.5, 2.0, 10.0, 40.0])
    K = single_scattering_kernel(edges, nodes, **GEOM)
    pred = K @ vals

    def e1(r: float) -> float:  # kink-aware θ quadrature of the pencil E1
        th0 = math.atan2(r, L)
        brk = [th0, *[t for t in nodes if t > th0]]
        tot = 0.0
        for t0, t1 in zip(brk[:-1], brk[1:], strict=True):
            tot += quad(lambda t: float(np.interp(t, nodes, vals)) * math.cos(t)
                        * math.exp(-SIGMA_T * (L + r * math.tan(t / 2))), t0, t1, epsabs=0, epsrel=1e-13)[0]
        return SIGMA_S * tot / r

    for i in range(3):
        lo, hi = edges[i], edges[i + 1]
        kinks = [L * math.tan(t) for t in nodes if lo < L * math.tan(t) < hi]
        ref = 2 * quad(lambda r: r * e1(r), lo, hi, points=kinks or None, epsabs=0, epsrel=1e-11, limit=200)[0] / (
            hi * hi - lo * lo)
        assert abs(pred[i] / ref - 1) < 1e-9, f"bin {i}: {pred[i]!r} vs {ref!r}"


def test_kernel_validation_and_edge_cases() -> None:
    nodes = np.linspace(0, 1.0, 11)
    with pytest.raises(ValueError, match="r_edges_mm"):
        single_scattering_kernel([1.0, 1.0, 2.0], nodes, **GEOM)
    with pytest.raises(ValueError, match="theta_nodes"):
        single_scattering_kernel([0.0, 1.0], [0.0, 4.0], **GEOM)
    with pytest.raises(ValueError, match="r_edges_mm"):
        single_scattering_kernel([-1.0, 1.0], nodes, **GEOM)
    # nodes entirely beyond π/2 never reach the screen
    assert not single_scattering_kernel([0.0, 1.0], [1.7, 2.0], **GEOM).any()
    # a node set covering only small angles leaves the large radii dark
    K = single_scattering_kernel([0.0, 1.0, 100.0, 200.0], [0.0, 0.5], **GEOM)
    assert K[0].sum() > 0 and not K[2].any()


# ---------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sigma_s": 0.02, "sigma_t": 0.01}, "sigma_s = 0.02"),
        ({"sigma_t": -0.01, "sigma_s": 0.0}, "sigma_t = -0.01"),
        ({"depth_mm": 0.0}, "depth_mm = 0.0"),
        ({"depth_mm": -5.0}, "depth_mm = -5.0"),
        ({"depth_mm": float("nan")}, "depth_mm = nan"),
        ({"sigma_t": float("nan")}, "sigma_t = nan"),
        ({"sigma_s": float("inf")}, "sigma_s = inf"),
        ({"power": float("nan")}, "power"),
        ({"beam_radius_mm": -1.0}, "beam_radius_mm"),
        ({"phase": "hg:2"}, r"\|g\| < 1"),
        ({"phase": 3}, "phase"),
    ],
)
def test_validation_errors(kwargs: dict, match: str) -> None:
    args = {"phase": HenyeyGreenstein(0.9), **GEOM, **kwargs}
    with pytest.raises(ValueError, match=match):
        single_scattering_irradiance(RADII, **args)


def test_radius_validation() -> None:
    with pytest.raises(ValueError, match="r_mm contains 0"):
        single_scattering_irradiance([0.0, 1.0], phase="hg:0.9", **GEOM)
    with pytest.raises(ValueError, match="negative"):
        single_scattering_irradiance([-1.0], phase="hg:0.9", **GEOM)
    with pytest.raises(ValueError, match="non-finite"):
        single_scattering_irradiance([np.nan], phase="hg:0.9", **GEOM)
    # with a beam radius the axis is fine
    assert np.isfinite(single_scattering_irradiance([0.0], phase="hg:0.9", **GEOM, beam_radius_mm=0.2)).all()
    with pytest.raises(ValueError, match="sigma_t = nan"):
        unscattered_power(depth_mm=L, sigma_t=float("nan"))
