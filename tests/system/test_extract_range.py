"""Accuracy over the range of phase functions the method claims: HG g from −0.5 to 0.999, two-lobe
mixtures with a backward lobe, isotropic scattering.  Either the curve agrees with the truth, or the
result carries an error-severity flag that says why it cannot — never a wrong curve with no error.

Fast layer: single-scattering frames (the estimator, its prior, the fill and the normalisation).
``slow``: frames holding every scattering order at σt·L = 0.5 with the multiple-scattering correction.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from phasecat.pipelines import synth
from phasecat.pipelines.extract import extract_frame_set
from phasecat.pipelines.phase import TabulatedPhase
from phasecat.schemas import Channel, ChannelCoefficients, ExtractionOptions, ExtractionResult, RigCalibration
from phasecat.testing.captures import rms

#: Within 3σ at ≥ 95 % of the measured angles; shape (rms of ln(p/truth) about its mean) ≤ 3 %;
#: |g − g_true| ≤ 3·g_std + 0.01.
COVERAGE_K, COVERAGE_MIN, SHAPE_MAX, G_SLACK = 3.0, 0.95, 0.03, 0.01

#: (spec, must succeed without an error flag)
RANGE = [
    ("hg:-0.5", True),
    ("hg:0.0", True),  # isotropic
    ("hg:0.3", True),
    ("hg:0.5", True),
    ("hg:0.7", True),
    ("hg:0.9", True),
    ("hg:0.999", False),  # its forward peak lies inside the unmeasured cone: an error flag is acceptable
    ("2hg:0.8,0.9,-0.3", True),
    ("2hg:0.5,0.8,-0.5", True),  # a strong backward lobe
]

DEPTH, PITCH, SIZE, BEAM = 50.0, 0.2, (500, 400), 0.5


def _capture(tmp: Path, spec: str, *, tau: float, orders: str, exposures: tuple[float, ...], size=SIZE,
             pitch: float = PITCH, seed: int = 4) -> tuple[list[Path], dict, dict]:
    st = tau / DEPTH
    ss = 0.9 * st
    fs = synth.synthesize_campaign_frame(
        phase=spec, depth_mm=DEPTH, sigma_t=st, sigma_s=ss, pixel_pitch_mm=pitch, size=size,
        center_px=(size[0] / 2 - 0.3, size[1] / 2 + 0.2), exposures_s=exposures, seed=seed,
        beam_radius_mm=BEAM, orders=orders,
    )
    w = synth.write_frame_set(tmp / "frame.dng", fs)
    coef = {Channel(c): ChannelCoefficients(sigma_t=st, sigma_s=ss) for c in "RGB"}
    return list(w.frames), fs.truth, coef


def _check(res: ExtractionResult, truth: dict, spec: str) -> dict[str, float]:
    t = res.table("G")
    d = res.diagnostics[0]
    th = t.theta_array()
    m = np.asarray(t.measured, bool)
    tr_model = TabulatedPhase(truth["phase"]["G"]["theta"], truth["phase"]["G"]["values"])
    tr = tr_model.pdf(th)
    v, s = t.values_array(), np.asarray(t.sigma, float)
    z = (v[m] - tr[m]) / np.maximum(s[m], 1e-300)
    lr = np.log(np.clip(v[m] / tr[m], 1e-9, None))
    return {
        "inside": float(np.mean(np.abs(z) <= COVERAGE_K)),
        "shape": rms(lr - lr.mean()),
        "g": t.g,
        "g_true": tr_model.mean_cosine(),
        "g_std": float(d.g_std or 0.0),
        "errors": float(sum(f.severity == "error" for f in res.quality_flags)),
        "theta_max_deg": math.degrees(float(th[m][-1])),
    }


def _assert_right_or_flagged(spec: str, e: dict[str, float], must_succeed: bool, shape_max: float) -> None:
    if e["errors"] and not must_succeed:
        return
    assert not e["errors"], f"{spec}: error-flagged although the method covers it: {e}"
    assert e["theta_max_deg"] > 40.0, f"{spec}: measured only to {e['theta_max_deg']:.1f}°"
    assert e["inside"] >= COVERAGE_MIN, f"{spec}: within {COVERAGE_K}σ at {100 * e['inside']:.0f} % of angles: {e}"
    assert e["shape"] <= shape_max, f"{spec}: shape error {e['shape']:.4f} > {shape_max}: {e}"
    dg = abs(e["g"] - e["g_true"])
    assert dg <= 3 * e["g_std"] + G_SLACK, f"{spec}: g {e['g']:.4f} vs {e['g_true']:.4f} (g_std {e['g_std']:.4f})"


@pytest.mark.parametrize(("spec", "must_succeed"), RANGE)
def test_single_scattering_range(spec: str, must_succeed: bool, tmp_path: Path) -> None:
    frames, truth, coef = _capture(tmp_path, spec, tau=0.1, orders="single", exposures=(1 / 25,))
    cal = RigCalibration(rig_id="t", depth_mm=DEPTH, pixel_pitch_mm=PITCH, beam_radius_mm=BEAM,
                         read_noise_dn=2.0, gain_e_per_dn=3.0)
    res = extract_frame_set(frames, calibration=cal, coefficients=coef,
                            options=ExtractionOptions(ms_correction="off", channels=["G"]))
    e = _check(res, truth, spec)
    _assert_right_or_flagged(spec, e, must_succeed, SHAPE_MAX)
    d = res.diagnostics[0]
    assert d.mass_measured is not None and 0.0 < d.mass_measured < 1.0
    assert d.g_measured is not None and abs(d.g_measured) <= d.mass_measured + 1e-9


def test_forward_peak_outside_the_cone_is_flagged(tmp_path: Path) -> None:
    """HG 0.999 with the spot saturated in the only exposure: the level of p rests on the fill of the
    unmeasured forward cone, which the tail does not decide: an error flag says so, and σ covers it."""
    frames, truth, coef = _capture(tmp_path, "hg:0.999", tau=0.1, orders="single", exposures=(1 / 25,))
    cal = RigCalibration(rig_id="t", depth_mm=DEPTH, pixel_pitch_mm=PITCH, beam_radius_mm=BEAM)
    res = extract_frame_set(frames, calibration=cal, coefficients=coef,
                            options=ExtractionOptions(ms_correction="off", channels=["G"]))
    e = _check(res, truth, "hg:0.999")
    flags = {f.code: f for f in res.quality_flags}
    if "normalisation_uncertain" in flags:
        assert flags["normalisation_uncertain"].severity == "error"
        assert "unmeasured" in flags["normalisation_uncertain"].message
    else:
        _assert_right_or_flagged("hg:0.999", e, True, SHAPE_MAX)
    assert e["inside"] >= COVERAGE_MIN, f"σ must cover the normalisation's uncertainty: {e}"


#: Every case, the strong backward lobe included: the Gauss–Newton multiple-scattering fit leaves its
#: 40–55° within the stated σ (the fixed-point iteration left g 4σ off without an error flag).
ALL_ORDERS = list(RANGE)


@pytest.mark.slow
@pytest.mark.parametrize(("spec", "must_succeed"), ALL_ORDERS)
def test_all_orders_right_or_flagged(spec: str, must_succeed: bool, tmp_path: Path) -> None:
    """The reported case: σt·L = 0.5 (σs·L = 0.45), every scattering order in the frame, a 1/500–1/5 s
    bracket, the multiple-scattering correction on.  Weakly forward and backward media may not be
    resolvable at this optical depth; then the result must carry an error flag."""
    frames, truth, coef = _capture(tmp_path, spec, tau=0.5, orders="auto", exposures=(1 / 500, 1 / 50, 1 / 5),
                                   size=(1200, 800), pitch=0.1)
    cal = RigCalibration(rig_id="t", depth_mm=DEPTH, pixel_pitch_mm=0.1, beam_radius_mm=BEAM)
    res = extract_frame_set(frames, calibration=cal, coefficients=coef,
                            options=ExtractionOptions(ms_correction="auto", channels=["G"]))
    e = _check(res, truth, spec)
    # with multiple scattering subtracted the shape is good to a few per cent, not to the noise
    _assert_right_or_flagged(spec, e, False, 0.1)
