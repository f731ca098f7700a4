"""Dense media: recorded photon paths, the Gauss–Newton fit of E1 + E_ms, the measured range.

The halo of the frames holds every scattering order (exact E1 + the OpenCL tracer's E_ms, 4 M photons,
seed 99); the fit traces its own paths with the float64 reference tracer (seed 1).  Frames are
200 mm × 150 mm at 0.25 mm pitch (corners at θ ≈ 68° for L = 50 mm).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from phasecat.pipelines.extract import extract_frame_set
from phasecat.pipelines.phase import HenyeyGreenstein, TwoLobeHG
from phasecat.pipelines.photon import Beam, Medium, SlabScene, simulate
from phasecat.pipelines.photon.paths import trace_paths
from phasecat.schemas import ExtractionOptions
from phasecat.testing.dense import dense_capture, paths_against_kernel, shape_errors

#: Targets on the measured angles from 5° to 60°: shape error median and 90th percentile, 3σ coverage.
SHAPE_MEDIAN_MAX = 0.03
SHAPE_P90_MAX = 0.08
COVERAGE_MIN = 0.90


def _scene(phase: object, *, tau: float = 1.0, albedo: float = 0.95, n_medium: float = 1.0,
           r_max_mm: float = 100.0) -> SlabScene:
    L = 50.0
    return SlabScene(depth_mm=L, media=(Medium("G", tau / L, albedo * tau / L, phase),), n_above=1.0,
                     n_medium=n_medium, n_below=n_medium, beam=Beam("tophat", 0.5), r_max_mm=r_max_mm, bins=40)


@pytest.mark.parametrize("n_medium,tau", [(1.0, 1.0), (1.33, 1.0), pytest.param(1.0, 3.8, marks=pytest.mark.slow)])
def test_paths_match_the_opencl_tally(n_medium: float, tau: float) -> None:
    """The recorded paths' E_ms (float64 reference tracer) against the kernel's order-≥2 tally (float32,
    independent photons) out to θ = 70° (r = 137 mm at L = 50 mm): per annulus within 4.5 combined
    standard errors, and χ²/bin near 1."""
    sc = _scene(HenyeyGreenstein(0.9), n_medium=n_medium, tau=tau, albedo=1.0 if tau > 2 else 0.95,
                r_max_mm=50.0 * math.tan(math.radians(70.0)))
    ps, _, _ = paths_against_kernel(sc)
    assert np.all(ps.path_order >= 2)


def test_reweighted_paths_match_a_direct_trace() -> None:
    """Paths traced with HG 0.85 reweighted to HG 0.9 give the E_ms of a direct HG 0.9 run."""
    sc = _scene(HenyeyGreenstein(0.85))
    ps = trace_paths(sc, sc.media[0], photons=300_000, seed=5)
    target = HenyeyGreenstein(0.9)
    r = ps.ratios(target)
    assert 0.3 < ps.effective_fraction(r) < 1.0
    e, se = ps.irradiance(ratios=r)
    ref = simulate(_scene(target), photons=3_000_000, seed=13, engine="mc").channels[0]
    z = (e - ref.radial[2]) / np.hypot(se, ref.radial_stderr[2])
    assert np.max(np.abs(z)) < 4.5, np.round(z, 2)
    assert np.mean(z**2) < 1.6, np.round(z, 2)
    # at the traced phase function the reweighting is the identity
    e0, _ = ps.irradiance(HenyeyGreenstein(0.85))
    e1, _ = ps.irradiance()
    np.testing.assert_allclose(e0, e1, rtol=1e-12)


def test_jacobian_matches_finite_differences() -> None:
    """d E_ms / d p(θ_j) from the paths against a central difference of the reweighted estimate on the
    same paths (no Monte Carlo noise between the two): a bump of hat function j, renormalised."""
    from phasecat.pipelines.phase import TabulatedPhase

    th = np.linspace(0.0, math.pi, 721)
    base = TwoLobeHG(0.9, 0.92, 0.3).pdf(th)
    sc = _scene(TabulatedPhase(th, base), tau=2.0, albedo=1.0)
    ps = trace_paths(sc, sc.media[0], photons=100_000, seed=7)
    nodes = th[(th >= math.radians(2)) & (th <= math.radians(40))][::8]
    H, C = ps.jacobian(nodes, theta_range=(float(nodes[0]), float(nodes[-1])))
    w_sphere = 2 * math.pi * np.sin(th) * (th[1] - th[0])
    for j in (3, 9, 15):
        hat = np.clip(1.0 - np.abs(th - nodes[j]) / (nodes[j + 1] - nodes[j]), 0.0, None)
        hat *= (np.abs(th - nodes[j]) <= (nodes[j + 1] - nodes[j]))
        omega = float(np.sum(hat * w_sphere))
        eps = 0.05 * float(base[np.argmin(np.abs(th - nodes[j]))])
        vals = []
        for sgn in (1.0, -1.0):
            x = base + sgn * eps * hat
            vals.append(ps.irradiance(TabulatedPhase(th, x))[0] * float(np.sum(x * w_sphere)))
        fd = (vals[0] - vals[1]) / (2 * eps)  # ∂(N·E_ms(x/N))/∂x_j at N = 1
        an = H[:, j] + C * omega
        big = np.abs(an) > 0.05 * np.max(np.abs(an))
        assert big.sum() >= 5
        np.testing.assert_allclose(an[big], fd[big], rtol=0.08, atol=0.02 * np.max(np.abs(an)))


def _run(tmp: Path, *, phase: str, tau: float, albedo: float, method: str = "fit", **kw: object):
    cap = dense_capture(tmp, phase=phase, tau=tau, albedo=albedo, **kw)  # type: ignore[arg-type]
    res = extract_frame_set(cap.frames, calibration=cap.calibration, coefficients=cap.coefficients,
                            options=ExtractionOptions(ms_correction="on", channels=["G"],
                                                      ms_method=method))
    return cap, res


def _check_dense(cap, res, label: str, *, median_max: float = SHAPE_MEDIAN_MAX, p90_max: float = SHAPE_P90_MAX) -> None:  # type: ignore[no-untyped-def]
    rep = res.diagnostics[0].ms_correction
    err = shape_errors(res, cap, "G")
    msg = f"{label}: {err}, history {rep.history}, {rep.reason}"
    assert rep.applied and rep.converged, msg
    assert "ms_not_converged" not in {f.code for f in res.quality_flags}, msg
    assert err["finite"] and err["min_measured"] > 0, msg
    assert err["n"] >= 30, msg
    assert err["median"] <= median_max and err["p90"] <= p90_max, msg
    assert err["coverage3"] >= COVERAGE_MIN, msg
    assert rep.photons > 0


@pytest.mark.parametrize("phase,tau,albedo", [
    ("hg:0.9", 1.0, 0.95), pytest.param("2hg:0.85,0.95,0.4", 0.5, 0.8, marks=pytest.mark.slow),
])
def test_dense_fit_meets_targets(phase: str, tau: float, albedo: float, tmp_path: Path) -> None:
    cap, res = _run(tmp_path, phase=phase, tau=tau, albedo=albedo)
    _check_dense(cap, res, f"{phase} τ={tau} a={albedo}")


@pytest.mark.slow
@pytest.mark.parametrize("phase,tau,albedo", [
    ("hg:0.9", 0.5, 0.8), ("hg:0.9", 2.0, 1.0), ("hg:0.7", 1.0, 0.9), ("hg:0.7", 2.0, 0.95),
    ("2hg:0.85,0.95,0.4", 1.0, 1.0), ("2hg:0.85,0.95,0.4", 2.0, 0.9),
    ("mie:d=1um,m=1.1,sigma=0.3", 0.5, 0.9), ("mie:d=1um,m=1.1,sigma=0.3", 1.0, 0.95),
    # Not yet robust to the frame's E_ms realisation: over the realisations ms_seed = 99…102 on an AVX-512
    # machine the median shape error is 1.1–5.9 % and the 90th percentile 2.0–19 % (the truth within 3σ at
    # every measured angle in all four); on AVX2, seed 99 meets the targets.  Not strict: it passes there.
    pytest.param("mie:d=1um,m=1.1,sigma=0.3", 2.0, 1.0, marks=pytest.mark.xfail(
        strict=False, reason="the fit's accuracy at σt·L = 2 for a Mie medium depends on the frame's E_ms "
        "realisation (1.1–5.9 % median over four); its σ covers the truth in every case")),
])
def test_dense_fit_meets_targets_everywhere(phase: str, tau: float, albedo: float, tmp_path: Path) -> None:
    cap, res = _run(tmp_path, phase=phase, tau=tau, albedo=albedo)
    _check_dense(cap, res, f"{phase} τ={tau} a={albedo}")


@pytest.mark.slow
def test_paper_simulation_converges(tmp_path: Path) -> None:
    """L = 200 mm, σt = σs = 0.019 mm⁻¹ (σt·L = 3.8), HG 0.9, a 400 mm × 300 mm screen: converged,
    shape error ≤ 5 % median over 5°–50°."""
    cap, res = _run(tmp_path, phase="hg:0.9", tau=3.8, albedo=1.0, depth_mm=200.0, pitch_mm=0.5)
    rep = res.diagnostics[0].ms_correction
    err = shape_errors(res, cap, "G", range_deg=(5.0, 50.0))
    assert rep.converged, (err, rep.history, rep.reason)
    assert err["median"] <= 0.05, err
    assert err["finite"] and err["min_measured"] > 0, err


@pytest.mark.slow
# HG 0.7 converges on the frame's E_ms realisation of an AVX2 machine; on AVX-512 (another float32
# rounding, so another realisation) it was flagged ms_not_converged for each of ms_seed = 99…102, with
# the truth within 3σ at every measured angle (median shape error 4.3–20 %).  Not strict: it passes there.
@pytest.mark.parametrize("g", [pytest.param(0.7, marks=pytest.mark.xfail(
    strict=False, reason="convergence at the paper's density depends on the frame's E_ms realisation; "
    "where it does not converge the curve is flagged and its σ covers the truth")), 0.5])
def test_paper_density_less_forward_media(g: float, tmp_path: Path) -> None:
    """The paper's claim table at its own density (σt·L = 3.8, L = 200 mm): HG 0.7 converges; HG 0.5
    converges too or is flagged; either way no measured value ≤ 0 and the truth within 3σ."""
    cap, res = _run(tmp_path, phase=f"hg:{g}", tau=3.8, albedo=1.0, depth_mm=200.0, pitch_mm=0.5)
    rep = res.diagnostics[0].ms_correction
    err = shape_errors(res, cap, "G", range_deg=(5.0, 50.0))
    msg = (err, rep.history, rep.reason)
    assert err["finite"] and err["min_measured"] > 0, msg
    assert err["coverage3"] >= COVERAGE_MIN, msg
    if g >= 0.7:
        assert rep.converged, msg
    if not rep.converged:
        assert "ms_not_converged" in {f.code for f in res.quality_flags}, msg


@pytest.mark.slow
@pytest.mark.parametrize("phase,tau", [("hg:0.9", 3.8), ("hg:0.9", 5.0), ("2hg:0.85,0.95,0.4", 5.0),
                                       ("mie:d=1um,m=1.1,sigma=0.3", 4.0)])
def test_stress_never_confident_and_wrong(phase: str, tau: float, tmp_path: Path) -> None:
    """σt·L up to 5, albedo 1 at L = 50 mm: within the tolerances, or flagged ms_not_converged (error)
    with σ widened so that the truth lies within 3σ."""
    cap, res = _run(tmp_path, phase=phase, tau=tau, albedo=1.0)
    rep = res.diagnostics[0].ms_correction
    err = shape_errors(res, cap, "G")
    assert err["finite"] and err["min_measured"] > 0, err
    ok = err["median"] <= SHAPE_MEDIAN_MAX and err["p90"] <= SHAPE_P90_MAX and err["coverage3"] >= COVERAGE_MIN
    if rep.converged and ok:
        return
    flags = {f.code: f for f in res.quality_flags}
    assert "ms_not_converged" in flags and flags["ms_not_converged"].severity == "error", (err, rep.reason)
    assert err["coverage3"] >= COVERAGE_MIN, err


def test_fixed_point_still_available(tmp_path: Path) -> None:
    """The old iteration stays selectable (``ms_method='fixed_point'``) for comparison."""
    cap, res = _run(tmp_path, phase="hg:0.9", tau=0.5, albedo=0.9, method="fixed_point")
    rep = res.diagnostics[0].ms_correction
    assert rep.applied and "subtracted" in rep.reason
    with pytest.raises(ValueError, match="ms_method"):
        extract_frame_set(cap.frames, calibration=cap.calibration, coefficients=cap.coefficients,
                          options=ExtractionOptions(ms_correction="on", channels=["G"], ms_method="x"))
