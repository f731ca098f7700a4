"""The screen-response calibration and the extraction share one front end: on the same frames they
find the same beam centre and bin the same radial profile (fast).

Both run the same code (``phasecat.pipelines.extract.frontend``), so the centre and the bins' radii and
means must agree exactly, not within a tolerance.  The bins' standard errors may differ in one
stated way only: the extraction widens them by its centre-error term, which the calibration's fit
leaves out, so the extraction's are never smaller.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from phasecat.pipelines.calibration.screen import calibrate_screen_response
from phasecat.pipelines.extract import channel as extract_channel
from phasecat.pipelines.extract import extract_frame_set
from phasecat.pipelines.synth import synthesize_campaign_frame, write_frame_set
from phasecat.schemas import Channel, ChannelCoefficients, ExtractionOptions, RigCalibration

CHANNELS = ["R", "G"]


@pytest.fixture(scope="module")
def capture(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[str], RigCalibration]:
    """A small reference bracket (HG 0.5, σt = σs = 0.03 mm⁻¹, single scattering, T = 1 − 0.3 sin²θ)."""
    fs = synthesize_campaign_frame(phase="hg:0.5", depth_mm=10.0, sigma_t=0.03, sigma_s=0.03, pixel_pitch_mm=0.06,
                                   size=(240, 240), center_px=(121.3, 118.6), exposures_s=[1 / 400, 1 / 25, 1 / 5],
                                   screen_response="1-0.3sin2", orders="single", seed=11)
    frames = [str(p) for p in write_frame_set(tmp_path_factory.mktemp("shared") / "ref.dng", fs).frames]
    return frames, RigCalibration(rig_id="t", depth_mm=10.0, pixel_pitch_mm=0.06, beam_radius_mm=0.5)


def _extraction_bins(frames: list[str], cal: RigCalibration, monkeypatch: pytest.MonkeyPatch) -> tuple[Any, dict]:
    """The extraction's result and the bins it selected per channel (recorded as it selects them)."""
    seen: list[Any] = []
    select = extract_channel.select_bins

    def recording(prof: Any, **kw: Any) -> Any:
        sel = select(prof, **kw)
        seen.append(sel)
        return sel

    monkeypatch.setattr(extract_channel, "select_bins", recording)
    coef = {Channel(c): ChannelCoefficients(sigma_t=0.03, sigma_s=0.03) for c in CHANNELS}
    res = extract_frame_set(frames, calibration=cal, coefficients=coef,
                            options=ExtractionOptions(channels=CHANNELS, ms_correction="off"))
    return res, dict(zip(CHANNELS, seen, strict=True))


@pytest.mark.parametrize("given_center", [False, True], ids=["found", "rig"])
def test_same_center_and_profile(capture: tuple[list[str], RigCalibration], monkeypatch: pytest.MonkeyPatch,
                                 given_center: bool) -> None:
    frames, cal = capture
    if given_center:
        cal = cal.model_copy(update={"beam_center_px": (121.3, 118.6)})
    sc = calibrate_screen_response(frames, calibration=cal, phase="hg:0.5", sigma_t=0.03, sigma_s=0.03,
                                   channels=CHANNELS, ms_correction="off")
    res, bins = _extraction_bins(frames, cal, monkeypatch)
    # the same centre, to the last bit (and near the true one)
    assert sc.beam_center_px == res.beam_center_px
    assert np.hypot(res.beam_center_px[0] - 121.3, res.beam_center_px[1] - 118.6) < 0.5
    for c in CHANNELS:
        prof, sel = sc.profiles[c], bins[c]
        assert np.array_equal(prof["r_mm"], sel.r), c
        assert np.array_equal(prof["y"], sel.y), c
        assert sel.y.size >= 10
        # the extraction adds the centre's error to the bins' noise; nothing else differs
        if given_center or res.beam_center_std_px == 0:
            assert np.array_equal(prof["se"], sel.se), c
        else:
            assert np.all(sel.se >= prof["se"]), c


def test_rig_center_outside_the_frame_is_refused_by_both(capture: tuple[list[str], RigCalibration]) -> None:
    """A fix in the shared front end reaches both: the check of the rig's beam centre."""
    frames, cal = capture
    bad = cal.model_copy(update={"beam_center_px": (400.0, 10.0)})
    with pytest.raises(ValueError, match="lies outside"):
        calibrate_screen_response(frames, calibration=bad, phase="hg:0.5", sigma_t=0.03, sigma_s=0.03,
                                  channels=CHANNELS, ms_correction="off")
    with pytest.raises(ValueError, match="lies outside"):
        extract_frame_set(frames, calibration=bad, options=ExtractionOptions(channels=CHANNELS, ms_correction="off"))
