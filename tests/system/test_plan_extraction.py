"""The planner's predicted measured range against what the extraction measures on synthetic frames of
the same design (all scattering orders, the same rig): within 5° at both ends, for the paper's dense
medium as it is (the range ends early, in multiple scattering), for the design the planner recommends
to reach 40° (one exposure per capture) and for that design's four captures of the automatic bracket."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from phasecat.pipelines import synth
from phasecat.pipelines.extract import extract_frame_set
from phasecat.pipelines.plan import plan_measurement
from phasecat.schemas import Channel, ChannelCoefficients, ExtractionOptions, RigCalibration
from tests.support.photon import require_opencl

#: The paper's medium at its 200 mm depth; a 550 mm screen (70°) seen with 2 mm pixels (coarse, quick).
ST, L, R, PITCH, BEAM = 0.019, 200.0, 550.0, 2.0, 0.5


@pytest.fixture(scope="module")
def plan() -> Any:
    require_opencl()
    return plan_measurement(sigma_t=ST, sigma_s=ST, phase="hg:0.9", depth_mm=L, screen_radius_mm=R,
                            pixel_pitch_mm=PITCH, beam_radius_mm=BEAM, dilutions=(1, 2), captures=(1,),
                            exposures=(1.0,), theta_wanted_deg=40.0)


@pytest.fixture(scope="module")
def bracket_plan() -> Any:
    require_opencl()
    return plan_measurement(sigma_t=ST, sigma_s=ST, phase="hg:0.9", depth_mm=L, screen_radius_mm=R,
                            pixel_pitch_mm=PITCH, beam_radius_mm=BEAM, dilutions=(2,), captures=(4,))


def _measured_deg(tmp: Path, *, depth_mm: float, sigma: float, exposures: tuple[float, ...],
                  captures: int) -> tuple[float, float]:
    """Synthesise one capture of the design (orders "all") and extract it: the G channel's range."""
    n = int(2 * R / PITCH) + 4
    fs = synth.synthesize_campaign_frame(
        phase="hg:0.9", depth_mm=depth_mm, sigma_t=sigma, sigma_s=sigma, pixel_pitch_mm=PITCH, size=(n, n),
        center_px=(0.5 * n + 0.3, 0.5 * n - 0.2), exposures_s=tuple(t / 25 for t in exposures) * captures, seed=5, beam_radius_mm=BEAM,
        orders="all", ms_photons=2_000_000,
    )
    written = synth.write_frame_set(tmp / "frame.dng", fs)
    cal = RigCalibration(rig_id="plan", depth_mm=depth_mm, pixel_pitch_mm=PITCH, beam_radius_mm=BEAM,
                         read_noise_dn=2.0, gain_e_per_dn=3.0, screen_radius_mm=R)
    coef = {Channel(c): ChannelCoefficients(sigma_t=sigma, sigma_s=sigma) for c in "RGB"}
    res = extract_frame_set(list(written.frames), calibration=cal, coefficients=coef,
                            options=ExtractionOptions(channels=["G"]))
    diag = res.diagnostics[0]
    assert diag.ms_correction is not None and diag.ms_correction.applied, diag.ms_correction
    return math.degrees(diag.theta_min), math.degrees(diag.theta_max)


@pytest.mark.parametrize("which", ["as_is", "recommended", "four_bracketed"])
def test_predicted_range_matches_the_extraction(plan: Any, bracket_plan: Any, which: str, tmp_path: Path) -> None:
    if which == "four_bracketed":
        pred = bracket_plan.designs[0]
        assert pred.design.captures == 4 and len(pred.exposures) >= 2, pred.exposures
    elif which == "recommended":
        pred = plan.recommended
        assert pred is not None, plan.advice
        assert pred.design.dilution > 1.0
    else:
        pred = next(p for p in plan.designs if p.design.dilution == 1.0)
    d = pred.design
    lo, hi = _measured_deg(tmp_path, depth_mm=d.depth_mm, sigma=ST / d.dilution, exposures=pred.exposures,
                           captures=d.captures)
    p_lo, p_hi = pred.predicted_measured_deg
    msg = f"{which}: predicted {p_lo:.1f}°–{p_hi:.1f}°, measured {lo:.1f}°–{hi:.1f}°"
    print(msg)
    assert abs(p_hi - hi) <= 5.0 and abs(p_lo - lo) <= 5.0, msg
