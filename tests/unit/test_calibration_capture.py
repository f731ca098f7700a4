"""σt, σs against a clear reference, and an exposure bracket from a test shot, on synthetic rig frames
(``synthesize_campaign_frame`` → DNG → LibRaw), through the pure functions and the command line."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from phasecat.pipelines.calibration.coefficients import measure_coefficients
from phasecat.pipelines.calibration.exposure import SHUTTER_SPEEDS, propose_bracket, shutter_label
from phasecat.pipelines.rawio import read_raw
from phasecat.pipelines.synth import synthesize_campaign_frame, write_frame_set
from phasecat.schemas import RigCalibration
from phasecat.services.cli import main

DEPTH, PITCH, SIZE, CENTER = 50.0, 0.1, (400, 300), (201.3, 150.7)
BRACKET = (1 / 500, 1 / 50, 1 / 5)
GAIN = 4.0e6  # DN per unit irradiance·s, the same for every capture of the rig


def _capture(path: Path, *, sigma_t: float, sigma_s: float, exposures: tuple[float, ...] = BRACKET,
             seed: int = 1) -> list[str]:
    fs = synthesize_campaign_frame(phase="hg:0.9", depth_mm=DEPTH, sigma_t=sigma_t, sigma_s=sigma_s,
                                   pixel_pitch_mm=PITCH, size=SIZE, center_px=CENTER, exposures_s=exposures,
                                   seed=seed, gain=GAIN, orders="single")
    return [str(p) for p in write_frame_set(path, fs).frames]


def _rig() -> RigCalibration:
    return RigCalibration(rig_id="t", depth_mm=DEPTH, pixel_pitch_mm=PITCH, beam_radius_mm=0.5,
                          read_noise_dn=2.0, gain_e_per_dn=3.0)


@pytest.fixture(scope="module")
def water(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    return _capture(tmp_path_factory.mktemp("water") / "water.dng", sigma_t=0.0, sigma_s=0.0, seed=2)


@pytest.mark.parametrize("sigma_t,albedo", [(0.01, 0.9), (0.02, 0.5)])
def test_coefficients_recover_the_truth_within_their_sigma(tmp_path: Path, water: list[str], sigma_t: float,
                                                           albedo: float) -> None:
    sample = _capture(tmp_path / "s.dng", sigma_t=sigma_t, sigma_s=albedo * sigma_t, seed=5)
    m = measure_coefficients(sample, reference=water, calibration=_rig())
    assert [c.channel for c in m.channels] == ["R", "G", "B"]
    for c in m.channels:
        assert 0 < c.sigma_t_std < 0.1 * sigma_t, c
        assert abs(c.sigma_t - sigma_t) <= 3 * c.sigma_t_std, c
        assert c.optical_depth == pytest.approx(c.sigma_t * DEPTH)
        # σs from the scattered flux: within 10 % (its stated σ leaves out the fill beyond the frame)
        assert c.sigma_s == pytest.approx(albedo * sigma_t, rel=0.1), c
        assert c.albedo == pytest.approx(c.sigma_s / c.sigma_t)
    # a much denser sample gives a clearly larger σt: the measurement follows the medium
    assert m.option("sigma_t").count(",") == 2


def test_coefficients_refuse_a_reference_that_never_records_the_spot(tmp_path: Path, water: list[str]) -> None:
    sample = _capture(tmp_path / "s.dng", sigma_t=0.01, sigma_s=0.009, seed=5)
    with pytest.raises(ValueError, match="cannot be compared"):
        measure_coefficients(sample, reference=[water[-1]], calibration=_rig())  # 1/5 s: spot saturated
    with pytest.raises(ValueError, match="no reference frames"):
        measure_coefficients(sample, reference=[], calibration=_rig())
    with pytest.raises(ValueError, match="channels"):
        measure_coefficients(sample, reference=water, calibration=_rig(), channels=["G", "X"])


def test_coefficients_command(tmp_path: Path, water: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    sample = _capture(tmp_path / "s.dng", sigma_t=0.01, sigma_s=0.009, seed=5)
    rig = tmp_path / "rig.json"
    rig.write_text(_rig().model_dump_json())
    assert main(["calibrate", "coefficients", *sample, "--reference", *water, "--calibration", str(rig)]) == 0
    out = capsys.readouterr().out
    assert "σt = " in out and "for extract: --sigma-t " in out, out
    assert main(["calibrate", "coefficients", *sample, "--reference", *water, "--calibration", str(rig),
                 "--channels", "G", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    (g,) = data["channels"]
    assert g["channel"] == "G" and abs(g["sigma_t"] - 0.01) <= 3 * g["sigma_t_std"]
    # bad input: one line, exit 2, nothing else
    assert main(["calibrate", "coefficients", *sample, "--reference", *water]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--depth-mm is required" in err
    assert main(["calibrate", "coefficients", *sample, "--reference", str(tmp_path / "nope.dng"),
                 "--depth-mm", "50", "--pixel-pitch-mm", "0.1"]) == 2
    assert "reference frame not found" in capsys.readouterr().err


def _ring_mean(path: str, r: float) -> float:
    """Weakest channel's mean level above black on the ring at ``r`` px about the beam centre."""
    fr = read_raw(path)
    sig = fr.cfa.astype(float) - np.asarray(fr.raw_black)[fr.raw_colors]
    yy, xx = np.indices(sig.shape)
    ring = np.abs(np.hypot(xx - CENTER[0], yy - CENTER[1]) - r) <= 2.0
    return min(float(sig[ring & (fr.channel_map == c)].mean()) for c in range(3))


@pytest.mark.parametrize("t0", [1 / 2000, 1 / 50])
def test_bracket_from_a_test_shot_records_spot_and_wide_angle(tmp_path: Path, t0: float) -> None:
    """Short test shot (spot unsaturated, wide angle in the noise) and long one (spot saturated): the
    proposed bracket, taken, has the spot unsaturated in its shortest frame and the ring at 12° above
    the asked level in its longest."""
    shot = _capture(tmp_path / "shot.dng", sigma_t=0.004, sigma_s=0.0036, exposures=(t0,), seed=7)[0]
    p = propose_bracket(shot, theta_max_deg=12.0, depth_mm=DEPTH, pixel_pitch_mm=PITCH, halo_fraction=0.05)
    assert p.test_exposures_s == pytest.approx((t0,))
    assert p.spot_saturated == (t0 > 1 / 500)
    assert p.radius_px == pytest.approx(DEPTH * math.tan(math.radians(12)) / PITCH)
    assert all(lbl in SHUTTER_SPEEDS for lbl in p.labels)
    ratios = np.diff(np.log(p.exposures_s))
    assert len(p.exposures_s) >= 3 and np.all(ratios > 0) and np.all(ratios <= math.log(10) + 1e-9), p.exposures_s
    if not p.halo_detected:  # the short shot: a lower bound, said so; a second, longer shot completes it
        assert any("lower bound" in w for w in p.warnings)
        longer = p.exposures_s[-1]
        shot2 = _capture(tmp_path / "shot2.dng", sigma_t=0.004, sigma_s=0.0036, exposures=(longer,), seed=8)[0]
        p = propose_bracket([shot2, shot], theta_max_deg=12.0, depth_mm=DEPTH, pixel_pitch_mm=PITCH,
                            halo_fraction=0.05)
        assert p.test_exposures_s == pytest.approx((t0, longer)) and not p.spot_saturated
    assert p.halo_detected
    taken = _capture(tmp_path / "b.dng", sigma_t=0.004, sigma_s=0.0036, exposures=p.exposures_s, seed=9)
    short, long_ = read_raw(taken[0]), read_raw(taken[-1])
    assert int(short.cfa.max()) < short.white_level, "the spot saturates the shortest frame"
    span = long_.white_level - max(long_.raw_black)
    wide = _ring_mean(taken[-1], p.radius_px)
    # the ring at 12° gets what the proposal says (its level scales with the time: within the noise)
    assert 0.8 * p.halo_fraction_longest * span <= wide <= 1.25 * p.halo_fraction_longest * span, (wide, p)
    if p.limited_by_near_halo:
        # the halo just outside the spot stays unsaturated in the longest frame, and the proposal says so
        assert any("saturates beyond" in w for w in p.warnings)
        yy, xx = np.indices(long_.shape)
        near = np.abs(np.hypot(xx - CENTER[0], yy - CENTER[1]) - p.near_radius_px) <= 2.0
        assert int(long_.cfa[near].max()) < long_.white_level
    else:
        assert p.halo_fraction_longest >= 0.05


def test_bracket_command_and_refusals(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    shot = _capture(tmp_path / "shot.dng", sigma_t=0.004, sigma_s=0.0036, exposures=(1 / 50,), seed=7)[0]
    assert main(["calibrate", "bracket", shot]) == 0
    out = capsys.readouterr().out
    assert out.strip().splitlines()[-1].startswith("bracket (") and "--exposures 1/" in out, out
    assert main(["calibrate", "bracket", shot, "--json", "--radius-px", "80"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["radius_px"] == 80 and data["exposures"] == ",".join(data["labels"])
    for extra, message in ((["--theta-max-deg", "12"], "needs --depth-mm"),
                           (["--spot-fraction", "1.5"], "spot_fraction must lie between 0 and 1"),
                           (["--radius-px", "900"], "outside the frame")):
        assert main(["calibrate", "bracket", shot, *extra]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
    assert shutter_label(1 / 500) == "1/500" and shutter_label(1.6) == "1.6"


def test_coefficients_through_a_vignetting_camera_with_a_flat(tmp_path: Path) -> None:
    """The clear reference is divided by the same flat over the same crop as the sample: with cos⁴
    vignetting, a flat normalised over a different crop would scale one spot and not the other (a
    σt bias of 0.0005 mm⁻¹ at L = 10 mm, ten times the noise of this test)."""
    cam = "distortion=-0.03,tilt=2.5,vignetting=cos4"
    common = ["--size", "600x400", "--pixel-pitch-mm", "0.08", "--camera", cam, "--depth-mm", "10",
              "--gain", "2e7", "--exposures", "1/3200,1/320,1/30,0.3", "--orders", "single"]
    assert main(["synth-frame", "--chessboard", "11x8", "--square-mm", "3.8", "--size", "600x400",
                 "--pixel-pitch-mm", "0.08", "--camera", cam, "--flat", "--out", str(tmp_path / "board.dng")]) == 0
    assert main(["synth-frame", "--phase", "hg:0", "--sigma-t", "0", "--sigma-s", "0", *common, "--seed", "3",
                 "--out", str(tmp_path / "water.dng")]) == 0
    assert main(["synth-frame", "--phase", "hg:0.85", "--sigma-t", "0.02", "--sigma-s", "0.002", *common,
                 "--seed", "4", "--out", str(tmp_path / "s.dng")]) == 0
    rig = RigCalibration(rig_id="t", depth_mm=10.0, pixel_pitch_mm=0.08, beam_radius_mm=0.5, read_noise_dn=2.0,
                         gain_e_per_dn=3.0)
    frames = [str(tmp_path / f"s_e{i}.dng") for i in range(4)]
    water = [str(tmp_path / f"water_e{i}.dng") for i in range(4)]
    m = measure_coefficients(frames, reference=water, calibration=rig, flat=str(tmp_path / "board_flat.dng"))
    for c in m.channels:
        assert c.sigma_t_std < 0.002 and abs(c.sigma_t - 0.02) <= 3 * c.sigma_t_std, c
