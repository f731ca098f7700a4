"""Multiple-scattering correction against frames that hold every scattering order.

The halo of the synthetic frames is the exact E1 plus E_ms from the photon tracer (20 M photons, seed
99); the correction simulates E_ms itself with its own seed and its current estimate of p.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from phasecat.pipelines.extract import extract_frame_set
from phasecat.pipelines.phase import HenyeyGreenstein
from phasecat.schemas import ExtractionOptions
from phasecat.testing.captures import all_orders_profile, errors, make_capture, rms

#: The correction must cut the rms error of the uncorrected inverse estimate at least this much.
MS_IMPROVEMENT_MIN = 3.0


def _capture(tmp: Path, *, tau: float, albedo: float, depth_mm: float = 50.0, pitch: float = 0.1, seed: int = 5):
    st = tau / depth_mm
    phase = HenyeyGreenstein(0.9)
    size = (800, 600)
    prof = all_orders_profile(
        phase=phase, depth_mm=depth_mm, sigma_t=st, sigma_s=albedo * st, beam_radius_mm=0.5,
        r_max_mm=math.hypot(*size) * pitch,
    )
    return make_capture(tmp, phase="hg:0.9", tau=tau, albedo=albedo, depth_mm=depth_mm, pitch_mm=pitch,
                        size=size, center=(410.3, 290.7), seed=seed, profiles={c: prof for c in "RGB"})


@pytest.mark.parametrize("tau,albedo", [(0.25, 0.8), (1.0, 1.0)])
def test_ms_correction_cuts_error(tau: float, albedo: float, tmp_path: Path) -> None:
    cap = _capture(tmp_path, tau=tau, albedo=albedo)
    run = {
        mode: extract_frame_set(cap.frames, calibration=cap.calibration, coefficients=cap.coefficients,
                                options=ExtractionOptions(ms_correction=mode, channels=["G"]))
        for mode in ("off", "on")
    }
    before = rms(errors(run["off"], cap, "G")["rel"])
    after = rms(errors(run["on"], cap, "G")["rel"])
    rep = run["on"].diagnostics[0].ms_correction
    assert rep is not None and rep.applied and rep.iterations >= 2 and rep.photons > 0
    assert rep.converged, f"τ={tau}, a={albedo}: not converged, history {rep.history}"
    assert before / after >= MS_IMPROVEMENT_MIN, (
        f"τ={tau}, a={albedo}: rms error {before:.4f} → {after:.4f} (×{before / after:.1f} < {MS_IMPROVEMENT_MIN})"
    )
    assert "ms_not_converged" not in {f.code for f in run["on"].quality_flags}
    # auto decides to correct here (E_ms is far above the noise) and says why
    auto = extract_frame_set(cap.frames, calibration=cap.calibration, coefficients=cap.coefficients,
                             options=ExtractionOptions(ms_correction="auto", channels=["G"],
                                                       ms_max_iterations=2))
    assert auto.diagnostics[0].ms_correction is not None and auto.diagnostics[0].ms_correction.applied
    # without the correction the result flags the optical thickness
    assert "optically_thick" in {f.code for f in run["off"].quality_flags}


def test_auto_skips_thin_media(tmp_path: Path) -> None:
    """σs·L = 0.001: E_ms is far below the noise, auto skips the tracer and says so."""
    cap = make_capture(tmp_path, phase="hg:0.9", tau=0.001, size=(400, 300), center=(200.5, 150.5), seed=3)
    res = extract_frame_set(cap.frames, calibration=cap.calibration, coefficients=cap.coefficients,
                            options=ExtractionOptions(ms_correction="auto", channels=["G"]))
    rep = res.diagnostics[0].ms_correction
    assert rep is not None and not rep.applied and "below the noise" in rep.reason
    assert rep.photons == 0


@pytest.mark.slow
def test_paper_setting_reports_how_far_it_gets(tmp_path: Path) -> None:
    """The paper's own simulation: L = 200 mm, σt = σs = 0.019 mm⁻¹ (σt·L = 3.8), HG 0.9.  Single
    scattering is a small part of the signal.  Whatever the outcome, the result must report it:
    iterations, history, convergence, and an error flag (not a confident curve) when it fails."""
    cap = _capture(tmp_path, tau=3.8, albedo=1.0, depth_mm=200.0, pitch=0.4)
    off = extract_frame_set(cap.frames, calibration=cap.calibration, coefficients=cap.coefficients,
                            options=ExtractionOptions(ms_correction="off", channels=["G"]))
    assert "optically_thick" in {f.code for f in off.quality_flags}
    on = extract_frame_set(cap.frames, calibration=cap.calibration, coefficients=cap.coefficients,
                           options=ExtractionOptions(ms_correction="on", channels=["G"]))
    rep = on.diagnostics[0].ms_correction
    assert rep is not None and rep.applied and rep.photons > 0 and len(rep.history) == rep.iterations
    codes = {f.code for f in on.quality_flags}
    before = rms(errors(off, cap, "G")["rel"])
    after = rms(errors(on, cap, "G")["rel"])
    print(f"paper setting: rms error {before:.3f} → {after:.3f}, iterations {rep.iterations}, "
          f"converged {rep.converged}, history {[round(h, 4) for h in rep.history]}")
    if rep.converged:
        assert after < before, f"converged but not better: {before:.3f} → {after:.3f}"
    else:
        assert "ms_not_converged" in codes
        flag = next(f for f in on.quality_flags if f.code == "ms_not_converged")
        assert flag.severity == "error"
    assert "optically_thick" in codes


def test_correction_off_widens_sigma_by_its_predicted_bias_and_warns(tmp_path: Path) -> None:
    """σt·L = 0.25 with the correction off: the curve is several σ off at large angles unless σ carries
    the predicted bias; with it, the truth (up to the level) lies within 3σ at most measured angles."""
    import numpy as np

    cap = _capture(tmp_path, tau=0.25, albedo=0.8)
    off = extract_frame_set(cap.frames, calibration=cap.calibration, coefficients=cap.coefficients,
                            options=ExtractionOptions(ms_correction="off", channels=["G"]))
    flags = {f.code: f for f in off.quality_flags}
    assert "ms_uncorrected" in flags and flags["ms_uncorrected"].severity == "warning", list(flags)
    rep = off.diagnostics[0].ms_correction
    assert rep is not None and not rep.applied and rep.ms_fraction is not None and rep.ms_fraction > 0.01
    t = off.table("G")
    th, m = t.theta_array(), np.asarray(t.measured, bool)
    truth = cap.truth_model("G").pdf(th[m])
    v, s = t.values_array()[m], np.asarray(t.sigma)[m]
    level = float(np.exp(np.mean(np.log(v / truth))))  # the shape is what the bias moves
    inside = float(np.mean(np.abs(v / level - truth) <= 3 * s / level))
    assert inside >= 0.8, f"truth within 3σ at {100 * inside:.0f} % of the measured angles"
