"""Screen response: specs, the forward model's T factor, the photon tally weight, refusals (fast)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from phasecat.pipelines import forward
from phasecat.pipelines.calibration.response import parse_screen_response, screen_weight_table
from phasecat.pipelines.calibration.screen import calibrate_screen_response
from phasecat.pipelines.extract.kernel import annulus_kernel
from phasecat.pipelines.phase import parse_phase_spec
from phasecat.pipelines.synth import synthesize_campaign_frame
from phasecat.schemas import RigCalibration


def test_specs() -> None:
    t, text = parse_screen_response("1-0.3sin2")
    th = np.radians([0.0, 30.0, 90.0])
    assert np.allclose(t(th), 1 - 0.3 * np.sin(th) ** 2) and text == "1-0.3sin2"
    t, _ = parse_screen_response("cos:0.5")
    assert np.allclose(t(th[:2]), np.cos(th[:2]) ** 0.5)
    for bad in ("1-2sin2", "banana", "table:/nonexistent"):
        with pytest.raises(ValueError, match="screen response"):
            parse_screen_response(bad)


def test_forward_and_kernel_weight_by_incidence_angle() -> None:
    t, _ = parse_screen_response("1-0.3sin2")
    ph = parse_phase_spec("hg:0.7")
    r = np.array([2.0, 8.0, 15.0])
    e = forward.single_scattering_irradiance(r, phase=ph, depth_mm=10, sigma_t=0.05, sigma_s=0.04)
    et = forward.single_scattering_irradiance(r, phase=ph, depth_mm=10, sigma_t=0.05, sigma_s=0.04, screen_response=t)
    # light at r arrives from θ ≥ atan(r/L): the ratio lies below T(atan(r/L)) and decreases with r
    ratio = et / e
    assert np.all(ratio < t(np.arctan(r / 10))) and np.all(np.diff(ratio) < 0)
    # the kernel's exact T factor agrees with the forward model; column scaling by T at the nodes is close
    nodes = np.linspace(0.0, math.pi / 2, 400)
    edges = np.linspace(1.0, 15.0, 29)
    K = annulus_kernel(edges, nodes, depth_mm=10, sigma_t=0.05, sigma_s=0.04)
    Kt = annulus_kernel(edges, nodes, depth_mm=10, sigma_t=0.05, sigma_s=0.04, screen_response=t)
    p = ph.pdf(nodes)
    assert np.max(np.abs((K * t(nodes)[None, :]) @ p / (Kt @ p) - 1)) < 2e-4
    centres = 0.5 * (edges[1:] + edges[:-1])
    ef = forward.single_scattering_irradiance(centres, phase=ph, depth_mm=10, sigma_t=0.05, sigma_s=0.04,
                                              screen_response=t)
    assert np.max(np.abs(Kt @ p / ef - 1)) < 5e-3  # bin average vs bin centre


def test_photon_tally_weight() -> None:
    from phasecat.pipelines.photon import Medium, SlabScene, simulate

    kw = dict(depth_mm=10.0, media=(Medium(channel="G", sigma_t=0.05, sigma_s=0.05, phase=parse_phase_spec("hg:0.6")),),
              r_max_mm=20.0, bins=10)
    a = simulate(SlabScene(**kw), photons=200_000, seed=3, engine="mc").channels[0]
    one = simulate(SlabScene(**kw, screen_response=(1.0, 1.0)), photons=200_000, seed=3, engine="mc").channels[0]
    t, _ = parse_screen_response("1-0.3sin2")
    w = simulate(SlabScene(**kw, screen_response=screen_weight_table(t)), photons=200_000, seed=3,
                 engine="mc").channels[0]
    assert np.array_equal(np.asarray(a.radial), np.asarray(one.radial))  # T = 1 changes nothing, bit for bit
    ra, rw = np.asarray(a.radial[1]), np.asarray(w.radial[1])
    ok = ra > 0
    assert np.all(rw[ok] < ra[ok]) and np.all(rw[ok] >= 0.7 * ra[ok] - 1e-12)
    # energy tallies stay physical
    assert a.total_transmittance.value == pytest.approx(w.total_transmittance.value)
    with pytest.raises(ValueError, match="screen_response"):
        SlabScene(**kw, screen_response=(1.0, float("nan")))


@pytest.fixture(scope="module")
def small_frames() -> tuple[list, RigCalibration]:
    fs = synthesize_campaign_frame(phase="hg:0.5", depth_mm=10.0, sigma_t=0.03, sigma_s=0.03, pixel_pitch_mm=0.015,
                                   size=(160, 160), exposures_s=[1 / 400, 1 / 25], orders="single", seed=2)
    cal = RigCalibration(rig_id="t", depth_mm=10.0, pixel_pitch_mm=0.015, beam_radius_mm=0.5)
    return fs.frames, cal


@pytest.mark.parametrize("phase,cause", [("hg:1.5", "not a valid phase function"),
                                         ("2hg:0.5,0.9", "not a valid phase function"),
                                         ("banana:1", "not a valid phase function")])
def test_refuses_invalid_reference_phase(small_frames: tuple[list, RigCalibration], phase: str, cause: str) -> None:
    frames, cal = small_frames
    with pytest.raises(ValueError, match=cause):
        calibrate_screen_response(frames, calibration=cal, phase=phase, sigma_t=0.03, sigma_s=0.03,
                                  exposure_times_s=[1 / 400, 1 / 25], ms_correction="off")


def test_refuses_under_ten_degrees(small_frames: tuple[list, RigCalibration]) -> None:
    frames, cal = small_frames
    with pytest.raises(ValueError, match=r"cover only .*at least 10°"):
        calibrate_screen_response(frames, calibration=cal, phase="hg:0.5", sigma_t=0.03, sigma_s=0.03,
                                  exposure_times_s=[1 / 400, 1 / 25], ms_correction="off")


def test_refuses_bad_coefficients(small_frames: tuple[list, RigCalibration]) -> None:
    frames, cal = small_frames
    with pytest.raises(ValueError, match="exceeds sigma_t"):
        calibrate_screen_response(frames, calibration=cal, phase="hg:0.5", sigma_t=0.01, sigma_s=0.03,
                                  exposure_times_s=[1 / 400, 1 / 25])


def test_old_calibration_still_loads(tmp_path) -> None:
    path = tmp_path / "old.json"
    path.write_text('{"rig_id": "old", "depth_mm": 20, "pixel_pitch_mm": 0.05, "beam_radius_mm": 0.5}')
    cal = RigCalibration.from_file(path)
    assert cal.mapping is None and cal.screen_response is None


@pytest.mark.slow
def test_screen_response_with_multiple_scattering(tmp_path) -> None:
    """A reference with σs·L = 0.2 holding every scattering order: the traced, T-weighted multiple
    scattering in the fit removes most of the bias that a single-scattering fit has at large angles."""
    from phasecat.pipelines.synth import write_frame_set

    t_true, _ = parse_screen_response("1-0.3sin2")
    fs = synthesize_campaign_frame(phase="hg:0.5", depth_mm=10.0, sigma_t=0.02, sigma_s=0.02, pixel_pitch_mm=0.06,
                                   size=(400, 400), exposures_s=[1 / 400, 1 / 25, 1 / 5], orders="all",
                                   ms_photons=2_000_000, screen_response="1-0.3sin2", seed=4)
    frames = [str(p) for p in write_frame_set(tmp_path / "ref.dng", fs).frames]
    cal = RigCalibration(rig_id="t", depth_mm=10.0, pixel_pitch_mm=0.06, beam_radius_mm=0.5)
    kw = dict(calibration=cal, phase="hg:0.5", sigma_t=0.02, sigma_s=0.02, channels=["G"])
    on = calibrate_screen_response(frames, ms_correction="on", ms_photons=500_000, **kw).response
    off = calibrate_screen_response(frames, ms_correction="off", **kw).response
    assert on.reference is not None and on.reference.ms_correction
    dev = {}
    for name, r in (("on", on), ("off", off)):
        th = np.asarray(r.theta)
        m = (th >= r.theta_min) & (th <= r.theta_max)
        dev[name] = float(np.max(np.abs(np.asarray(r.values)[m] - t_true(th[m]))))
    assert dev["off"] > 0.1
    assert dev["on"] < 0.3 * dev["off"] and dev["on"] < 0.05, dev
