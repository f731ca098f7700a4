"""Quality flags and coefficients from a clear-water reference frame."""

from __future__ import annotations

from pathlib import Path

import pytest

from phasecat.pipelines.extract import extract_frame_set
from phasecat.schemas import ExtractionOptions
from phasecat.testing.captures import errors, make_capture, rms

BRACKET = (1 / 25 / 8192, 1 / 25 / 256, 1 / 25 / 8, 1 / 25)


def _codes(res: object) -> set[str]:
    return {f.code for f in res.quality_flags}  # type: ignore[attr-defined]


def test_flags_for_a_poor_capture(tmp_path: Path) -> None:
    """A dim frame (low SNR), a small screen (few measured angles) and a halo saturated far beyond the
    spot each raise their flag; a good capture raises none of them."""
    good = make_capture(tmp_path / "good", phase="hg:0.9", tau=0.02, size=(400, 300), center=(200.4, 150.2))
    res = extract_frame_set(good.frames, calibration=good.calibration, coefficients=good.coefficients,
                            options=ExtractionOptions(ms_correction="off", channels=["G"]))
    assert not _codes(res) & {"low_snr", "few_measured_angles", "halo_saturated", "beam_center_uncertain"}

    dim = make_capture(tmp_path / "dim", phase="hg:0.9", tau=0.02, size=(400, 300), center=(200.4, 150.2),
                       gain=2.0e4, seed=2)
    res = extract_frame_set(dim.frames, calibration=dim.calibration, coefficients=dim.coefficients,
                            options=ExtractionOptions(ms_correction="off", channels=["G"]))
    assert "low_snr" in _codes(res), res.quality_flags

    small = good.calibration.model_copy(update={"screen_radius_mm": 3.0})
    res = extract_frame_set(good.frames, calibration=small, coefficients=good.coefficients,
                            options=ExtractionOptions(ms_correction="off", channels=["G"], n_theta=91))
    assert "few_measured_angles" in _codes(res), res.quality_flags

    hot = make_capture(tmp_path / "hot", phase="hg:0.9", tau=0.02, size=(400, 300), center=(200.4, 150.2),
                       gain=good.truth["sensor"]["gain"] * 60, seed=3)
    res = extract_frame_set(hot.frames, calibration=hot.calibration, coefficients=hot.coefficients,
                            options=ExtractionOptions(ms_correction="off", channels=["G"]))
    assert "halo_saturated" in _codes(res), res.quality_flags
    assert res.diagnostics[0].theta_min > 0.02, "the saturated halo must not count as measured"


def test_unknown_coefficients_are_said(tmp_path: Path) -> None:
    cap = make_capture(tmp_path, phase="hg:0.9", tau=0.02, size=(400, 300), center=(200.4, 150.2))
    res = extract_frame_set(cap.frames, calibration=cap.calibration,
                            options=ExtractionOptions(ms_correction="auto", channels=["G"]))
    assert "coefficients_unknown" in _codes(res)
    rep = res.diagnostics[0].ms_correction
    assert rep is not None and not rep.applied and "unknown" in rep.reason
    with pytest.raises(ValueError, match="sigma_t and sigma_s"):
        extract_frame_set(cap.frames, calibration=cap.calibration,
                          options=ExtractionOptions(ms_correction="on", channels=["G"]))


def test_coefficients_from_reference_frame(tmp_path: Path) -> None:
    """Clear water on the same rig (same gain, same bracket): σt from the spot powers, σs from the halo
    scale, each within 3 of its stated standard deviations and within 10 %; the curve is then as good
    as with the true coefficients."""
    sample = make_capture(tmp_path / "s", phase="hg:0.9", tau=0.25, albedo=0.9, exposures=BRACKET, seed=51,
                          center=(430.2, 280.9))
    gain = sample.truth["sensor"]["gain"]
    water = make_capture(tmp_path / "w", phase="hg:0.9", tau=0.0, albedo=0.0, exposures=BRACKET, seed=52,
                         center=(430.2, 280.9), gain=gain)
    res = extract_frame_set(sample.frames, calibration=sample.calibration, reference=water.frames[0],
                            options=ExtractionOptions(ms_correction="off"),
                            exposure_times_s=None)
    st_true = sample.coefficients[next(iter(sample.coefficients))].sigma_t
    ss_true = sample.coefficients[next(iter(sample.coefficients))].sigma_s
    for d in res.diagnostics:
        c = d.coefficients_estimated
        assert c is not None, f"{d.channel}: no coefficients from the reference"
        assert c.sigma_t_std and c.sigma_s_std
        assert abs(c.sigma_t - st_true) < max(3 * c.sigma_t_std, 1e-6) and abs(c.sigma_t / st_true - 1) < 0.1, (
            f"{d.channel}: σt {c.sigma_t:.5f} ± {c.sigma_t_std:.5f}, truth {st_true}"
        )
        assert abs(c.sigma_s - ss_true) < 3 * c.sigma_s_std and abs(c.sigma_s / ss_true - 1) < 0.1, (
            f"{d.channel}: σs {c.sigma_s:.5f} ± {c.sigma_s_std:.5f}, truth {ss_true}"
        )
        assert rms(errors(res, sample, d.channel.value)["rel"]) < 0.02
