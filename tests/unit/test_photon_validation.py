"""Photon tracer against published slab values, adding-doubling, and the exact E1(r)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from phasecat.pipelines.photon import Beam, Medium, SlabScene, simulate
from phasecat.pipelines.photon.analytic import order1_profile, single_scattering
from tests.conftest import require
from tests.support.photon import chi2, pull, require_opencl


@pytest.fixture(scope="module", autouse=True)
def _opencl(opencl_device: str) -> None:
    require_opencl()


def _slab(tau: float, albedo: float, g: float | str, *, depth: float = 1.0, **kw) -> SlabScene:
    st = tau / depth
    phase = g if isinstance(g, str) else f"hg:{g}"
    return SlabScene(depth_mm=depth, media=(Medium("G", st, albedo * st, phase),), **kw)


def test_mcml_reference_case() -> None:
    # van de Hulst's values quoted in Table 6.1 of the MCML manual (Wang & Jacques 1992):
    # a = 0.9, τ = 2, g = 0.75, matched boundaries: Rd = 0.09739, Tt = 0.66096 (unscattered included).
    # Prahl's adding-doubling gives 0.0973947 / 0.6609577.
    scene = SlabScene(depth_mm=0.2, media=(Medium("G", 10.0, 9.0, "hg:0.75"),))
    out = simulate(scene, photons=1_000_000, seed=1, engine="mc")
    c = out.channel("G")
    rd, tt = c.tallies["diffuse_reflectance"], c.total_transmittance
    assert out.photons == 1_000_000
    assert abs(pull(rd.value, rd.stderr, 0.09739)) < 3, f"Rd {rd} vs 0.09739 (3 stderr)"
    assert abs(pull(tt.value, tt.stderr, 0.66096)) < 3, f"Tt {tt} vs 0.66096 (3 stderr)"
    # the standard errors are of the size binomial statistics predict (batch means are sane)
    assert 1.5e-4 < rd.stderr < 4e-4, rd
    assert c.tallies["specular_reflectance"].value == 0.0


# Adding-doubling oracle: iadpython 0.5.3, Sample(a, b=τ, g, n, n_above, n_below, quad_pts=24).rt()
# → (UR1, UT1): total reflectance (specular included) and total transmittance for collimated normal
# incidence.  The values are computed here (the package is a test dependency) and compared.
# iadpython's n_above / n_below are glass *slides* with air outside, not semi-infinite media, so only
# slabs in air (slides of index 1) are comparable; unequal indices above and below are checked
# against the NumPy reference tracer instead (test_photon_reference.py).
AD_CASES = [
    # (albedo, tau, g, n_medium, n_above, n_below) — source of each: iadpython adding-doubling
    (0.5, 1.0, 0.0, 1.0, 1.0, 1.0),      # isotropic, half albedo
    (0.99, 4.0, 0.9, 1.0, 1.0, 1.0),     # forward peaked, thick, nearly conservative
    (0.9, 0.5, -0.5, 1.0, 1.0, 1.0),     # backward lobe, thin
    (0.9, 2.0, 0.75, 1.4, 1.0, 1.0),     # mismatched slab in air (MCML-style Fresnel surfaces)
    (0.95, 1.0, 0.8, 1.33, 1.0, 1.0),    # water-like slab in air
]


@pytest.mark.parametrize("case", AD_CASES, ids=[f"a{c[0]}-t{c[1]}-g{c[2]}-n{c[3]}" for c in AD_CASES])
def test_against_adding_doubling(case: tuple[float, ...]) -> None:
    try:
        import iadpython as iad
    except ImportError:
        iad = None
    require(iad is not None, "iadpython (test dependency) is not installed")
    a, tau, g, n, n_above, n_below = case
    ur1, ut1, _, _ = iad.Sample(a=a, b=tau, g=g, n=n, n_above=n_above, n_below=n_below, quad_pts=24).rt()
    scene = _slab(tau, a, g, n_medium=n, n_above=n_above, n_below=n_below)
    out = simulate(scene, photons=400_000, seed=7, engine="mc")
    c = out.channel("G")
    r_tot = c.tallies["specular_reflectance"].value + c.tallies["diffuse_reflectance"].value
    r_err = c.tallies["diffuse_reflectance"].stderr
    tt = c.total_transmittance
    assert abs(pull(r_tot, r_err, float(ur1))) < 3.5, f"R {r_tot}±{r_err} vs AD {float(ur1):.6f}"
    assert abs(pull(tt.value, tt.stderr, float(ut1))) < 3.5, f"T {tt} vs AD {float(ut1):.6f}"


def test_unscattered_transmittance_is_beer_lambert() -> None:
    scene = _slab(0.7, 0.8, 0.6, depth=2.0)
    c = simulate(scene, photons=300_000, seed=3, engine="mc").channel("G")
    tu = c.tallies["unscattered_transmittance"]
    assert abs(pull(tu.value, tu.stderr, math.exp(-0.7))) < 3.5, tu
    # order-0 light is all in the first radial bin for a pencil beam
    assert np.all(c.radial[0, 1:] == 0)


@pytest.mark.parametrize(("phase", "beam_radius"), [("hg:0.9", 0.0), ("mie:d=1.0um,m=1.2,wl=550nm", 0.0),
                                                    ("hg:0.9", 0.2)])
def test_order1_profile_matches_exact_single_scattering(phase: str, beam_radius: float) -> None:
    # thin medium (τ = 0.05): order 1 is plentiful, orders ≥ 2 rare; pencil or top-hat beam
    beam = Beam("tophat", beam_radius) if beam_radius > 0 else Beam()
    scene = SlabScene(depth_mm=1.0, media=(Medium("G", 0.05, 0.045, phase),), beam=beam, bins=30, r_max_mm=1.5)
    c = simulate(scene, photons=2_000_000, seed=11, engine="mc").channel("G")
    exact = order1_profile(scene, scene.media[0])
    mc, err = c.radial[1], c.radial_stderr[1]
    x2, dof = chi2(mc, err, exact)
    assert dof >= 25
    # batch-means errors from 64 batches: allow χ²/dof up to 1.6 (p ≈ 1e-3 for 30 dof is ~1.9)
    assert x2 / dof < 1.6, f"χ²/dof = {x2 / dof:.2f} over {dof} bins"
    # and the total once-transmitted power agrees with the closed form of the analytic engine
    t1 = single_scattering(scene.media[0], 1.0).transmitted_once
    area = math.pi * np.diff(scene.r_edges_mm**2)
    inside = float(np.sum(exact * area))
    assert inside < t1 + 1e-9
    mc_in = float(np.sum(mc * area))
    mc_in_err = float(np.sqrt(np.sum((err * area) ** 2)))
    assert abs(pull(mc_in, mc_in_err, inside)) < 3.5, (mc_in, mc_in_err, inside)
    # the unscattered beam lands where the beam profile puts it
    from phasecat.pipelines.photon.analytic import order0_profile

    e0 = order0_profile(scene, math.exp(-0.05))
    err0 = c.radial_stderr[0]
    assert np.all(np.abs(c.radial[0] - e0) <= 4 * err0 + 1e-12 * e0.max()), (c.radial[0][:6], e0[:6])
