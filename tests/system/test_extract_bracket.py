"""A bracketed all-orders capture made like ``phasecat synth-frame`` and extracted like ``phasecat extract``.

The calibration holds only depth and pixel pitch, as on the command line: its beam radius is unset
(0) while the synthetic beam is a 0.5 mm disc.  The extraction must measure the spot itself, so that
the beam normalisation (spot power) and the sphere normalisation agree, the spot's edge stays out of
the halo bins, and the bracket is no worse than its best single frame.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from phasecat.pipelines.extract import extract_frame_set
from phasecat.pipelines.phase import HenyeyGreenstein
from phasecat.pipelines.synth import synthesize_campaign_frame, write_frame_set
from phasecat.schemas import Channel, ChannelCoefficients, ExtractionOptions, ExtractionResult, RigCalibration

DEPTH, PITCH, SIGMA_T, SIGMA_S = 50.0, 0.2, 0.01, 0.009
BEAM_RADIUS = 0.5
EXPOSURES = (1 / 500, 1 / 50, 1 / 5)
#: Beam and sphere normalisations agree to this (relative) on these frames.
NORMALISATION_TOL = 0.03
#: rms relative error of the bracket over the measured range, each channel.
BRACKET_RMS_MAX = 0.02
#: The bracket may exceed the best single frame's rms error by at most this (absolute).
BRACKET_VS_SINGLE_SLACK = 0.003
#: The measured beam radius is within this of the truth (relative).
RADIUS_TOL = 0.08


@pytest.fixture(scope="module")
def capture(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("bracket")
    fs = synthesize_campaign_frame(
        phase="hg:0.9", depth_mm=DEPTH, sigma_t=SIGMA_T, sigma_s=SIGMA_S, pixel_pitch_mm=PITCH,
        size=(600, 400), center_px=(305.7, 194.2), exposures_s=EXPOSURES, seed=3, beam_radius_mm=BEAM_RADIUS,
        orders="all", ms_photons=1_000_000,
    )
    written = write_frame_set(tmp / "ms.dng", fs)
    assert fs.truth["saturated_fraction"][0] == 0.0, "the shortest exposure must record the spot unsaturated"
    return {"frames": [str(p) for p in written.frames]}


def _extract(frames: list[str]) -> ExtractionResult:
    # what `phasecat extract … --depth-mm --pixel-pitch-mm --sigma-t --sigma-s` builds: no beam radius
    cal = RigCalibration(rig_id="cli", depth_mm=DEPTH, pixel_pitch_mm=PITCH)
    coef = {Channel(c): ChannelCoefficients(sigma_t=SIGMA_T, sigma_s=SIGMA_S) for c in "RGB"}
    return extract_frame_set(frames, calibration=cal, coefficients=coef,
                             options=ExtractionOptions(ms_photons=200_000))


def _rms(result: ExtractionResult, theta_min: float = 0.0) -> dict[str, float]:
    """rms relative error against the truth over the measured angles ≥ ``theta_min`` (rad), per channel."""
    truth = HenyeyGreenstein(0.9)
    out = {}
    for t in result.channels:
        th = t.theta_array()
        m = np.asarray(t.measured, bool) & (th >= theta_min - 1e-12)
        out[t.channel.value] = float(np.sqrt(np.mean((t.values_array()[m] / truth.pdf(th[m]) - 1.0) ** 2)))
    return out


def _theta_min(result: ExtractionResult) -> float:
    return max(d.theta_min for d in result.diagnostics)


@pytest.fixture(scope="module")
def bracket(capture: dict[str, Any]) -> ExtractionResult:
    return _extract(capture["frames"])


def test_spot_radius_measured(bracket: ExtractionResult) -> None:
    flags = [f for f in bracket.quality_flags if f.code == "beam_radius_measured"]
    assert flags, f"no beam_radius_measured flag: {[f.code for f in bracket.quality_flags]}"
    radius = float(flags[0].message.split("radius of ")[1].split(" mm")[0])
    assert abs(radius / BEAM_RADIUS - 1) < RADIUS_TOL, f"measured radius {radius} mm vs {BEAM_RADIUS} mm"
    # the result keeps the rig's own calibration
    assert bracket.calibration.beam_radius_mm == 0.0


def test_beam_and_sphere_normalisations_agree(bracket: ExtractionResult) -> None:
    for d in bracket.diagnostics:
        assert d.normalisation_beam is not None and d.normalisation_sphere is not None, d.channel
        ratio = d.normalisation_beam / d.normalisation_sphere
        assert abs(ratio - 1) < NORMALISATION_TOL, (
            f"{d.channel.value}: beam/sphere = {ratio:.4f} (tolerance ±{NORMALISATION_TOL})"
        )
    assert "normalisation_disagreement" not in {f.code for f in bracket.quality_flags}


def test_bracket_accuracy_and_no_worse_than_single_frames(
    bracket: ExtractionResult, capture: dict[str, Any]
) -> None:
    err = _rms(bracket)
    for ch, e in err.items():
        assert e <= BRACKET_RMS_MAX, f"{ch}: bracket rms error {e:.4f} > {BRACKET_RMS_MAX}"
    # single frames measure from other smallest angles: compare over the range they all measure
    singles = [_extract([f]) for f in capture["frames"]]
    lo = max(_theta_min(r) for r in [bracket, *singles])
    common = _rms(bracket, lo)
    single_err = [_rms(r, lo) for r in singles]
    for ch, e in common.items():
        best = min(s[ch] for s in single_err)
        assert e <= best + BRACKET_VS_SINGLE_SLACK, (
            f"{ch}: bracket rms {e:.4f} worse than the best single frame {best:.4f} above "
            f"{math.degrees(lo):.2f}° (singles {[round(s[ch], 4) for s in single_err]})"
        )
    assert math.isfinite(sum(err.values()))
