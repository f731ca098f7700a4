"""A calibrated rig end to end: chessboard → mapping, reference suspension → T(θ), then unknown samples
extracted through both — against the same frames extracted with one nominal pitch and no response.

The rig: a camera 300 mm under the screen, 3 % barrel distortion at the frame corners, 2.5° tilt,
cos⁴ vignetting (divided out by a flat field), and a diffuser with T(θ) = 1 − 0.3 sin²θ.  Shape
error: |p/p_true·c − 1| over 5°–55° with c the geometric-mean scale (the normalisation over the
sphere rests on the fill beyond the measured range, which this calibration does not change).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from phasecat.pipelines.calibration import PinholeCamera
from phasecat.pipelines.calibration.response import parse_screen_response
from phasecat.pipelines.calibration.screen import calibrate_screen_response
from phasecat.pipelines.extract import extract_frame_set
from phasecat.pipelines.phase import parse_phase_spec
from phasecat.pipelines.synth import (
    synthesize_campaign_frame,
    write_frame_set,
)
from phasecat.schemas import Channel, ChannelCoefficients, ExtractionOptions, RigCalibration
from phasecat.testing.calibration import BEAM, DEPTH, calibrate_synthetic_rig, shape_error

RESPONSE = "1-0.3sin2"


def _camera() -> PinholeCamera:
    return PinholeCamera(width=600, height=400, pitch_mm=0.08, distance_mm=300.0, tilt_deg=2.5,
                         distortion_corner=-0.03, vignetting="cos4", screen_center_mm=(0.4, -0.3))


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("rig")
    cam = _camera()
    r = calibrate_synthetic_rig(tmp, cam, RESPONSE, rig_id="sim", seed=1)
    geo, sc, cal = r.geometry, r.screen, r.calibration
    return {"tmp": tmp, "camera": cam, "geometry": geo, "screen": sc, "ref_frames": r.ref_frames,
            "calibration": cal.model_copy(update={"screen_response": sc.response})}


pytestmark = pytest.mark.slow


def test_geometry_residual(rig: dict[str, Any]) -> None:
    m = rig["geometry"].mapping
    assert m.residual_rms_mm < 0.05 and m.residual_max_mm < 0.05


def test_screen_response_within_uncertainty(rig: dict[str, Any]) -> None:
    r = rig["screen"].response
    truth, _ = parse_screen_response(RESPONSE)
    th = np.asarray(r.theta)
    t = np.asarray(r.values)
    s = np.asarray(r.sigma)
    m = (th >= r.theta_min) & (th <= r.theta_max)
    assert math.degrees(r.theta_max - r.theta_min) > 45 and r.theta_max <= r.theta[-1]
    assert r.values[0] == pytest.approx(1.0)
    # within the stated uncertainty (2σ: the 95 % interval) at ≥ 95 % of the calibrated angles
    inside = np.abs(t[m] - truth(th[m])) <= 2.0 * s[m]
    assert inside.mean() >= 0.95, (np.degrees(th[m][~inside]), (t[m] - truth(th[m]))[~inside], s[m][~inside])
    assert np.all(s[m] > 0) and np.all(s[m] < 0.01)
    # and the uncertainty is not a blanket: a flat screen (T = 1) is far outside it at 60°
    k = int(np.argmin(np.abs(th - math.radians(60))))
    assert abs(1.0 - t[k]) > 20 * s[k]


@pytest.mark.parametrize("spec", ["2hg:0.8,0.85,-0.3", "hg:0.8"])
def test_extraction_calibrated_vs_nominal(rig: dict[str, Any], spec: str) -> None:
    cam = rig["camera"]
    fs = synthesize_campaign_frame(phase=spec, depth_mm=DEPTH, sigma_t=0.05, sigma_s=0.04, camera=cam,
                                   screen_response=RESPONSE, exposures_s=[1 / 400, 1 / 25], orders="single",
                                   beam_radius_mm=BEAM, seed=7)
    frames = [str(f) for f in write_frame_set(rig["tmp"] / f"sample_{spec.split(':')[0]}.dng", fs).frames]
    coef = {Channel(c): ChannelCoefficients(sigma_t=0.05, sigma_s=0.04) for c in "RGB"}
    opts = ExtractionOptions(channels=["R", "G"], ms_correction="off")
    truth = parse_phase_spec(spec)
    flat = rig["tmp"] / "flat.dng"
    calibrated = extract_frame_set(frames, calibration=rig["calibration"], options=opts, coefficients=coef,
                                   flat=flat)
    nominal_cal = RigCalibration(rig_id="sim", depth_mm=DEPTH, pixel_pitch_mm=cam.pitch_mm, beam_radius_mm=BEAM)
    nominal = extract_frame_set(frames, calibration=nominal_cal, options=opts, coefficients=coef, flat=flat)
    assert calibrated.provenance is not None and calibrated.provenance.calibration_sha256
    assert "calibrated mapping" in (calibrated.provenance.notes or "")
    assert "T(θ) = 1" in (nominal.provenance.notes or "")
    for tc, tn in zip(calibrated.channels, nominal.channels, strict=True):
        th, e_cal = shape_error(tc.theta_array(), tc.values_array(), np.asarray(tc.measured), truth)
        thn, e_nom = shape_error(tn.theta_array(), tn.values_array(), np.asarray(tn.measured), truth)
        assert np.median(e_cal) <= 0.02 and np.percentile(e_cal, 90) <= 0.05, (spec, tc.channel, e_cal)
        assert float(e_nom[thn > math.radians(40)].max()) > 0.10, (spec, tn.channel, e_nom)
        assert float(e_cal[th > math.radians(40)].max()) < 0.05


def test_screen_refuses_narrow_range(rig: dict[str, Any]) -> None:
    with pytest.raises(ValueError, match=r"cover only .*° of measured angles.*at least 10°"):
        calibrate_screen_response([str(p) for p in rig["ref_frames"]], calibration=rig["calibration"],
                                  phase="hg:0.5", sigma_t=0.03, sigma_s=0.03, ms_correction="off", roi_radius_mm=2.4)


def test_cli_loop_and_refusals(rig: dict[str, Any], tmp_path: Path) -> None:
    from phasecat.services.cli import main

    tmp = rig["tmp"]
    out = tmp_path / "rig.yaml"
    assert main(["calibrate", "geometry", str(tmp / "board.dng"), "--pattern", "11x8", "--square-mm", "3.8",
                 "--rig-id", "sim", "--out", str(out), "--plot", str(tmp_path / "geo.png")]) == 0
    assert out.is_file() and (tmp_path / "geo.png").is_file()
    # 380 for 3.8 mm: refused (exit 2) before the fit, nothing written; 0.38 mm: written, with a warning line
    odd = tmp_path / "odd.yaml"
    assert main(["calibrate", "geometry", str(tmp / "board.dng"), "--pattern", "11x8", "--square-mm", "380",
                 "--out", str(odd)]) == 2 and not odd.exists()
    assert main(["calibrate", "geometry", str(tmp / "board.dng"), "--pattern", "11x8", "--square-mm", "0.38",
                 "--out", str(odd)]) == 0 and odd.is_file()
    from phasecat.services.commands.calibrate import load_calibration_dict

    pitch = load_calibration_dict(str(odd))["pixel_pitch_mm"]
    assert abs(pitch - load_calibration_dict(str(out))["pixel_pitch_mm"] / 10) < 1e-6, pitch
    frames = [str(p) for p in rig["ref_frames"]]
    base = ["calibrate", "screen", *frames, "--calibration", str(out), "--depth-mm", str(DEPTH), "--sigma-t", "0.03",
            "--sigma-s", "0.03", "--flat", str(tmp / "flat.dng"), "--ms-correction", "off"]
    bad = tmp_path / "bad.yaml"
    assert main([*base, "--phase", "hg:1.5", "--out", str(bad)]) == 2
    assert not bad.exists()
    assert main([*base, "--phase", "hg:0.5", "--out", str(out), "--plot", str(tmp_path / "T.png")]) == 0
    data = RigCalibration.from_file(out)
    assert data.mapping is not None and data.screen_response is not None
    assert data.screen_response.reference is not None and data.screen_response.reference.phase == "hg:0.5"
    assert main(["calibrate", "show", str(out)]) == 0
    # extraction through the CLI: the calibration wins over a nominal pitch and says so
    fs = synthesize_campaign_frame(phase="hg:0.8", depth_mm=DEPTH, sigma_t=0.05, sigma_s=0.04, camera=rig["camera"],
                                   screen_response=RESPONSE, exposures_s=[1 / 400, 1 / 25], orders="single",
                                   beam_radius_mm=BEAM, seed=9)
    w = write_frame_set(tmp_path / "s.dng", fs)
    res = tmp_path / "res.json"
    assert main(["extract", *map(str, w.frames), "--calibration", str(out), "--pixel-pitch-mm", "0.08", "--flat",
                 str(tmp / "flat.dng"), "--sigma-t", "0.05", "--sigma-s", "0.04", "--beam-radius-mm", str(BEAM),
                 "--channels", "G", "--ms-correction", "off", "--no-progress", "--out", str(res)]) == 0
    result = json.loads(res.read_text())
    assert "pixel_pitch_ignored" in [f["code"] for f in result["quality_flags"]]
    assert result["calibration"]["mapping"] is not None


def test_cli_geometry_refuses_no_board(rig: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from phasecat.services.cli import main

    out = tmp_path / "rig.yaml"
    assert main(["calibrate", "geometry", str(rig["tmp"] / "flat.dng"), "--pattern", "11x8", "--square-mm", "3.8",
                 "--out", str(out)]) == 2
    assert "no chessboard found" in capsys.readouterr().err
    assert not out.exists()
    assert main(["calibrate", "geometry", str(rig["tmp"] / "board.dng"), "--pattern", "10x7", "--square-mm", "3.8",
                 "--out", str(out)]) == 2
    assert "does not match the board" in capsys.readouterr().err
    assert not out.exists()
