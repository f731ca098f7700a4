"""The photon tracer against an independent forward model built from Mitsuba 3 (pipelines/photon/crosscheck.py).

Dense media: σt·L = 1 (L = 50 mm, albedo 0.95) and the paper's σt·L = 3.8 (L = 200 mm, σt = σs =
0.019 mm⁻¹), HG 0.9, 12 annuli out to θ = 70°; index-matched, and σt·L = 1 once more with water
(n = 1.33) under air.  Each side's per-annulus standard error comes from
independent batches; agreement is |a − b| ≤ 3·√(σa² + σb²) at all but at most one annulus, and the
transmitted power within 3σ.  Fixed seeds (the tracer is bit-reproducible; Mitsuba's numbers can move
within their noise between runs, see pipelines/photon/crosscheck.py).  The budgets (one to two minutes in all on this machine) put the
combined relative error of the median annulus near 3 %; the power test shows that this catches a 5 %
change of the albedo or a change of g from 0.9 to 0.88 by far.
"""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from phasecat.pipelines.photon.crosscheck import (
    CrossCase,
    ScreenEstimate,
    analytic_single,
    compare_screens,
    mitsuba_screen,
    tracer_screen,
)
from tests.conftest import require
from tests.support.photon import require_opencl

CASES = {
    "tau1": CrossCase(depth_mm=50.0, sigma_t=0.02, albedo=0.95, annuli=12),
    "tau3.8-paper": CrossCase(depth_mm=200.0, sigma_t=0.019, albedo=1.0, annuli=12),
    # water under air: Fresnel reflection and total internal reflection at the top on both sides
    "tau1-water": CrossCase(depth_mm=50.0, sigma_t=0.02, albedo=0.95, annuli=12, n_medium=1.33),
}
#: Mitsuba sensor paths per batch and batches (32 batches: the heavy tail of the next-event estimate
#: to the annulus under the beam makes 16-batch errors unreliable), tracer photons.
SPP, BATCHES, PHOTONS = 8000, 32, 4_000_000


def _prerequisites() -> None:
    require_opencl()
    require(importlib.util.find_spec("mitsuba") is not None, "Mitsuba 3 (the extra phasecat[render]) is not installed")


@pytest.fixture(scope="module")
def mitsuba_all() -> dict[str, ScreenEstimate]:
    _prerequisites()
    return {k: mitsuba_screen(c, spp=SPP, batches=BATCHES, seed=11) for k, c in CASES.items()}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(CASES))
def test_dense_screen_agrees_with_mitsuba(name: str, mitsuba_all: dict[str, ScreenEstimate]) -> None:
    case = CASES[name]
    a = tracer_screen(case, photons=PHOTONS, seed=7)
    b = mitsuba_all[name]
    c = compare_screens(a, b)
    rel = np.hypot(a.stderr, b.stderr) / b.irradiance
    # the test can fail: the combined noise is small enough to see a few-per-cent error
    assert float(np.median(rel)) < 0.04 and float(rel.max()) < 0.12, rel
    assert c.agree, (f"{name}: {c.outside} annuli beyond 3σ (allowed {c.allowed}), transmitted pull "
                     f"{c.transmitted_pull:.2f}; pulls {np.round(c.pulls, 2)}")
    assert c.chi2_per_dof < 2.5, c.chi2_per_dof
    assert 0.0 < b.transmitted < 1.0 and np.all(b.irradiance > 0)


@pytest.mark.slow
def test_comparison_detects_a_wrong_medium(mitsuba_all: dict[str, ScreenEstimate]) -> None:
    base = CASES["tau1"]
    b = mitsuba_all["tau1"]
    for wrong in (CrossCase(depth_mm=50.0, sigma_t=0.02, albedo=0.9, annuli=12),
                  CrossCase(depth_mm=50.0, sigma_t=0.02, albedo=0.95, phase="hg:0.88", annuli=12)):
        assert wrong.r_max_mm == base.r_max_mm
        c = compare_screens(tracer_screen(wrong, photons=PHOTONS, seed=7), b)
        assert not c.agree, f"albedo {wrong.albedo}, {wrong.phase}: pulls {np.round(c.pulls, 2)}"


@pytest.mark.slow
def test_single_scattering_of_both_sides_is_exact() -> None:
    """Orders 0 and 1 only (Mitsuba's max_depth = 2) against the exact model of pipelines/forward/:
    this checks each side's geometry, phase orientation and normalisation on their own."""
    _prerequisites()
    case = CASES["tau1"]
    exact = analytic_single(case)
    for est in (mitsuba_screen(case, spp=2500, batches=BATCHES, seed=5, max_depth=2),
                tracer_screen(case, photons=PHOTONS, seed=9, order="single")):
        c = compare_screens(est, exact)
        assert c.agree, f"{est.label}: pulls {np.round(c.pulls, 2)}, transmitted pull {c.transmitted_pull:.2f}"
        assert float(np.median(est.stderr / est.irradiance)) < 0.03
    # the unscattered beam: exp(−σt·L) of the power lands in the first annulus
    assert exact.transmitted > np.exp(-1.0)


def test_case_and_comparison_refuse_invalid_input() -> None:
    with pytest.raises(ValueError, match="albedo"):
        CrossCase(depth_mm=50.0, sigma_t=0.02, albedo=1.2)
    with pytest.raises(ValueError, match="sigma_t"):
        CrossCase(depth_mm=50.0, sigma_t=0.0, albedo=0.9)
    with pytest.raises(ValueError, match="theta_max_deg"):
        CrossCase(depth_mm=50.0, sigma_t=0.02, albedo=0.9, theta_max_deg=90.0)
    with pytest.raises(ValueError, match="n_medium"):
        CrossCase(depth_mm=50.0, sigma_t=0.02, albedo=0.9, n_medium=0.9)
    with pytest.raises(ValueError, match="annuli"):
        CrossCase(depth_mm=50.0, sigma_t=0.02, albedo=0.9, annuli=1)
    case = CrossCase(depth_mm=50.0, sigma_t=0.02, albedo=0.9, annuli=4)
    assert case.r_max_mm == pytest.approx(50.0 * np.tan(np.radians(70.0)))
    e = case.r_edges_mm
    one = ScreenEstimate(e, np.ones(4), np.full(4, 0.1), 0.5, 0.01, 1, "a")
    other = ScreenEstimate(np.linspace(0, 1, 4), np.ones(3), np.full(3, 0.1), 0.5, 0.01, 1, "b")
    with pytest.raises(ValueError, match="different annuli"):
        compare_screens(one, other)
    nan = ScreenEstimate(e, np.array([1.0, np.nan, 1.0, 1.0]), np.full(4, 0.1), 0.5, 0.01, 1, "nan")
    with pytest.raises(ValueError, match="non-finite"):
        compare_screens(one, nan)
    # pulls: three annuli 4.2σ off are more than the one allowed
    off = ScreenEstimate(e, np.array([1.0, 1.6, 1.6, 1.6]), np.full(4, 0.1), 0.5, 0.01, 1, "off")
    c = compare_screens(one, off)
    assert c.outside == 3 and c.allowed == 1 and not c.agree
    assert compare_screens(one, one).agree
    with pytest.raises(ValueError, match="spp"):
        mitsuba_screen(case, spp=0)
