"""Synthetic frames: pixel integration, noise statistics, centre placement, brackets, clipping, DNG sets."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from phasecat.pipelines.rawio import cfa_channel_map, read_raw
from phasecat.pipelines.synth import (
    RadialProfile,
    SensorModel,
    dark_frame,
    expose,
    expose_bracket,
    render_screen,
    synthesize_campaign_frame,
    write_frame_set,
)

RGB = ("R", "G", "B")
BLACKS = {"R": 500, "G": 512, "B": 530}


def _zero(r: np.ndarray) -> np.ndarray:
    return np.zeros_like(r)


def _halo(r: np.ndarray) -> np.ndarray:
    return 0.01 / r * np.exp(-r / 20.0)


# --- ideal irradiance --------------------------------------------------------------------------


def test_one_over_r_profile_is_integrated_over_pixels() -> None:
    h = 0.1
    e = render_screen({c: (lambda r: 1.0 / r) for c in RGB}, width=60, height=40, pixel_pitch_mm=h,
                      center_px=(30.0, 20.0))
    # ∫ 1/r over a square of half-side a centred on the singularity = 8 a ln(1 + √2)
    a = h / 2
    exact_centre = 8 * a * math.log(1 + math.sqrt(2)) / h**2
    assert e[20, 30] == pytest.approx(exact_centre, rel=1e-3), "centre pixel mean of a 1/r profile"

    def brute(i: int, j: int, n: int = 1200) -> float:
        o = (np.arange(n) + 0.5) / n - 0.5
        return float((1.0 / np.hypot((j + o[None, :] - 30) * h, (i + o[:, None] - 20) * h)).mean())

    for i, j in [(20, 31), (21, 31), (23, 34), (20, 45)]:
        assert e[i, j] == pytest.approx(brute(i, j), rel=2e-4), f"pixel ({i}, {j}) mean of a 1/r profile"


@pytest.mark.parametrize("profile, radius", [("disc", 0.5), ("gaussian", 0.3), ("disc", 0.0)])
def test_spot_power_is_conserved(profile: str, radius: float) -> None:
    h = 0.1
    power = {"R": 0.7, "G": 0.7, "B": 0.7}
    e = render_screen({c: _zero for c in RGB}, width=80, height=64, pixel_pitch_mm=h, center_px=(40.3, 31.8),
                      spot_power=power, beam_radius_mm=radius, beam_profile=profile)  # type: ignore[arg-type]
    assert e.sum() * h * h == pytest.approx(0.7, rel=2e-3), "unscattered power on the screen"


def test_spot_centroid_is_placed_sub_pixel(tmp_path: Path) -> None:
    h, centre = 0.1, (123.37, 77.81)
    power = dict.fromkeys(RGB, 1.0)
    e = render_screen({c: _zero for c in RGB}, width=256, height=160, pixel_pitch_mm=h, center_px=centre,
                      spot_power=power, beam_radius_mm=0.3, beam_profile="gaussian")
    jj, ii = np.meshgrid(np.arange(256), np.arange(160))
    assert (e * jj).sum() / e.sum() == pytest.approx(centre[0], abs=1e-3)
    assert (e * ii).sum() / e.sum() == pytest.approx(centre[1], abs=1e-3)
    # through the sensor and a DNG: noise moves the centroid by ≪ 0.05 px at this signal
    sensor = SensorModel(gain=8000.0 / (e.max() * 0.01), black_level=BLACKS)
    frame = read_raw(_write(tmp_path, expose(e, sensor=sensor, exposure_time_s=0.01, rng=4), sensor))
    lin = frame.linear().astype(np.float64)
    w = np.where(lin > 20 * sensor.read_noise_dn, lin, 0.0)
    assert not frame.saturated().any()
    assert (w * jj).sum() / w.sum() == pytest.approx(centre[0], abs=0.05)
    assert (w * ii).sum() / w.sum() == pytest.approx(centre[1], abs=0.05)


def _write(tmp_path: Path, cfa: np.ndarray, sensor: SensorModel) -> Path:
    from phasecat.pipelines.rawio import write_dng

    return write_dng(tmp_path / "x.dng", cfa, cfa_pattern=sensor.cfa_pattern, black_level=sensor.black_levels(),
                     white_level=sensor.white_level, exposure_time_s=0.01)


def test_each_sample_sees_its_own_channel_profile() -> None:
    level = {"R": 1.0, "G": 2.0, "B": 3.0}
    profiles = {c: (np.array([0.0, 1e3]), np.array([level[c]])) for c in RGB}  # (edges, bin means)
    e = render_screen(profiles, width=30, height=24, pixel_pitch_mm=0.2, cfa_pattern="BGGR")
    chmap = cfa_channel_map("BGGR", 24, 30)
    for c, i in (("R", 0), ("G", 1), ("B", 2)):
        np.testing.assert_allclose(e[chmap == i], level[c], rtol=1e-12)


def test_binned_and_callable_profiles_agree() -> None:
    edges = np.linspace(0.0, 40.0, 4001)
    centres = 0.5 * (edges[1:] + edges[:-1])
    tab = RadialProfile.from_arrays(edges, _halo(centres))
    fun = RadialProfile.from_callable(_halo, r_min=1e-4, r_max=50.0)
    r = np.array([0.5, 1.0, 5.0, 20.0])
    np.testing.assert_allclose(tab(r), fun(r), rtol=1e-4)
    np.testing.assert_allclose(fun(r), _halo(r), rtol=1e-5)
    assert fun.power_within(40.0) == pytest.approx(2 * math.pi * 0.01 * 20 * (1 - math.exp(-2)), rel=1e-5)


def test_bad_inputs_are_refused() -> None:
    with pytest.raises(ValueError, match="outside"):
        render_screen({c: _halo for c in RGB}, width=30, height=30, pixel_pitch_mm=0.1, center_px=(40, 5))
    with pytest.raises(ValueError, match="missing"):
        render_screen({"R": _halo}, width=30, height=30, pixel_pitch_mm=0.1)
    with pytest.raises(ValueError, match="non-finite"):
        render_screen({c: (lambda r: r * np.nan) for c in RGB}, width=30, height=30, pixel_pitch_mm=0.1)
    with pytest.raises(ValueError, match="gain"):
        SensorModel(gain=-1.0)
    with pytest.raises(ValueError, match="whole number"):
        SensorModel(black_level=511.5)


# --- sensor -------------------------------------------------------------------------------------


@pytest.mark.parametrize("signal_dn", [20.0, 2000.0])
def test_flat_field_mean_and_variance(signal_dn: float) -> None:
    sensor = SensorModel(gain=1.0, e_per_dn=3.0, read_noise_dn=2.0, black_level=BLACKS)
    t = 0.02
    flat = np.full((400, 400), signal_dn / (sensor.gain * t))
    f = expose(flat, sensor=sensor, exposure_time_s=t, rng=11).astype(np.float64)
    chmap = cfa_channel_map("RGGB", 400, 400)
    expected_var = signal_dn / sensor.e_per_dn + sensor.read_noise_dn**2 + 1 / 12  # shot + read + rounding
    for c, i in (("R", 0), ("G", 1), ("B", 2)):
        x = f[chmap == i] - BLACKS[c]
        n = x.size
        sd_mean = math.sqrt(expected_var / n)
        assert abs(x.mean() - signal_dn) < 5 * sd_mean, f"{c}: mean {x.mean()} vs {signal_dn} (5σ = {5 * sd_mean})"
        rel_sd_var = math.sqrt(2.0 / n)
        assert x.var(ddof=1) == pytest.approx(expected_var, rel=5 * rel_sd_var), (
            f"{c}: variance vs gain·signal + read² (5σ = {5 * rel_sd_var:.3f} relative)"
        )


def test_dark_frame_statistics() -> None:
    sensor = SensorModel(read_noise_dn=3.0, black_level=BLACKS, dark_current_dn_per_s=50.0)
    t = 2.0
    d = dark_frame(sensor, width=300, height=300, exposure_time_s=t, seed=5).astype(np.float64)
    chmap = cfa_channel_map("RGGB", 300, 300)
    expected_var = 50.0 * t / sensor.e_per_dn + 9.0 + 1 / 12
    x = d[chmap == 1] - BLACKS["G"]
    assert abs(x.mean() - 100.0) < 5 * math.sqrt(expected_var / x.size)
    assert x.var(ddof=1) == pytest.approx(expected_var, rel=5 * math.sqrt(2.0 / x.size))


def test_clipping_at_the_white_level() -> None:
    sensor = SensorModel(black_level=512, white_level=16383)
    ramp = np.tile(np.linspace(0.0, 3.0 * 16383, 200), (50, 1))
    f = expose(ramp, sensor=sensor, exposure_time_s=1.0, rng=2)
    assert f.max() == 16383 and f.dtype == np.uint16
    sure = ramp + 512 > 16383 + 300  # mean well above white: clipped for certain
    assert np.all(f[sure] == 16383)
    below = ramp + 512 < 16383 - 600
    assert np.all(f[below] < 16383)


def test_bracket_values_over_exposure_time_agree() -> None:
    h = 0.1
    power = dict.fromkeys(RGB, 0.5)
    e = render_screen({c: _halo for c in RGB}, width=160, height=120, pixel_pitch_mm=h, spot_power=power,
                      beam_radius_mm=0.3)
    times = [1 / 2000, 1 / 50, 1 / 12.5]
    sensor = SensorModel(gain=0.5 * 16000 / (_halo(np.array([0.6]))[0] * times[-1]), black_level=BLACKS)
    frames = expose_bracket(e, sensor=sensor, exposure_times_s=times, seed=9)
    black = np.vectorize(BLACKS.get)(np.array(RGB)[cfa_channel_map("RGGB", 120, 160)]).astype(np.float64)
    mean_dn = sensor.gain * e * times[-1]
    safe = mean_dn + black < sensor.white_level - 8 * np.sqrt(mean_dn / sensor.e_per_dn + 4)  # chosen on truth
    assert frames[-1][~safe].max() == sensor.white_level, "the spot saturates in the longest exposure"
    assert frames[0].max() < sensor.white_level, "the shortest exposure records the spot"
    truth = sensor.gain * e[safe]
    for f, t in zip(frames, times, strict=True):
        rate = (f[safe] - black[safe]) / t
        var = (sensor.gain * e[safe] * t / sensor.e_per_dn + 4 + 1 / 12) / t**2
        sd = math.sqrt(var.sum()) / safe.sum()
        assert abs(rate.mean() - truth.mean()) < 5 * sd, f"t = {t}: DN/s {rate.mean()} vs {truth.mean()}"
    # independent noise per frame, and the same scene
    assert not np.array_equal(frames[0], frames[1])


def test_fixed_seed_gives_identical_frames() -> None:
    e = np.full((40, 40), 1000.0)
    sensor = SensorModel()
    a = expose_bracket(e, sensor=sensor, exposure_times_s=[0.5], seed=3)
    b = expose_bracket(e, sensor=sensor, exposure_times_s=[0.5, 1.0], seed=3)
    c = expose_bracket(e, sensor=sensor, exposure_times_s=[0.5], seed=4)
    assert np.array_equal(a[0], b[0]), "adding an exposure must not change the earlier frames"
    assert not np.array_equal(a[0], c[0])


def test_same_frame_gives_byte_identical_dng(tmp_path: Path) -> None:
    from phasecat.pipelines.rawio import write_dng

    cfa = expose(np.full((30, 40), 500.0), sensor=SensorModel(), exposure_time_s=1.0, rng=1)
    one = write_dng(tmp_path / "a.dng", cfa, exposure_time_s=0.04).read_bytes()
    two = write_dng(tmp_path / "b.dng", cfa, exposure_time_s=0.04).read_bytes()
    assert one == two, "content-addressed storage needs deterministic files (no timestamps)"


# --- whole captures (phase model + forward model) -----------------------------------------------


@pytest.fixture(scope="module")
def hg_set() -> object:
    return synthesize_campaign_frame(
        phase="hg:0.9", depth_mm=50.0, sigma_t=[0.010, 0.012, 0.014], sigma_s=[0.009, 0.010, 0.011],
        pixel_pitch_mm=0.25, size=(240, 160), center_px=(101.3, 83.6), exposures_s=[1 / 2000, 1 / 25],
        seed=7, dark=True,
    )


def test_campaign_frame_follows_the_forward_model(hg_set: object) -> None:
    from phasecat.pipelines import forward
    from phasecat.pipelines.phase import parse_phase_spec

    fs = hg_set
    assert len(fs.frames) == 2 and len(fs.darks) == 2  # type: ignore[attr-defined]
    cx, cy = fs.truth["geometry"]["beam_center_px"]  # type: ignore[attr-defined]
    assert (cx, cy) == (101.3, 83.6)
    chmap = cfa_channel_map("RGGB", 160, 240)
    for i, j in [(83, 140), (20, 30), (150, 230)]:
        c = RGB[chmap[i, j]]
        r = math.hypot(j - cx, i - cy) * 0.25
        coeff = fs.truth["coefficients"][c]  # type: ignore[attr-defined]
        e1 = forward.single_scattering_irradiance(
            np.array([r]), phase=parse_phase_spec("hg:0.9"), depth_mm=50.0, sigma_t=coeff["sigma_t"],
            sigma_s=coeff["sigma_s"], beam_radius_mm=0.5,
        )[0]
        assert fs.irradiance[i, j] == pytest.approx(e1, rel=1e-3), f"pixel ({i}, {j}) vs E1(r = {r:.2f} mm)"  # type: ignore[attr-defined]
    white = fs.sensor.white_level  # type: ignore[attr-defined]
    assert fs.frames[1].max() == white, "the spot saturates at the long exposure"  # type: ignore[attr-defined]
    assert fs.frames[0].max() < white, "the short exposure records the spot unsaturated"  # type: ignore[attr-defined]


def test_truth_sidecar_validates_against_the_schemas(hg_set: object, tmp_path: Path) -> None:
    from phasecat import schemas
    written = write_frame_set(tmp_path / "milk.dng", hg_set)  # type: ignore[arg-type]
    assert [p.name for p in written.frames] == ["milk_e0.dng", "milk_e1.dng"]
    assert [p.name for p in written.darks] == ["milk_dark_e0.dng", "milk_dark_e1.dng"]
    doc = json.loads(written.sidecar.read_text())
    for c in RGB:
        table = schemas.PhaseFunctionTable.model_validate(doc["phase"][c])
        assert table.channel == c and table.g == pytest.approx(0.9, abs=1e-6)
    schemas.RigCalibration.model_validate(doc["calibration"])
    medium = schemas.Medium.model_validate(doc["medium"])
    assert medium.coefficients[schemas.Channel.B].sigma_t == 0.014
    for entry, cfa in zip(doc["frames"], hg_set.frames, strict=True):  # type: ignore[attr-defined]
        frame = read_raw(tmp_path / entry["file"], sidecar=written.sidecar)
        assert np.array_equal(frame.cfa, cfa), "DNG round trip is bit-exact"
        assert frame.exposure_time_s == pytest.approx(entry["exposure_time_s"], rel=1e-9)
        assert frame.black_levels == {c: 512.0 for c in RGB}
        assert len(entry["sha256"]) == 64


def test_cli_writes_one_dng_per_exposure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from phasecat.services.cli import main

    out = tmp_path / "frame.dng"
    rc = main(["synth-frame", "--phase", "2hg:0.8,0.9,-0.3", "--depth-mm", "50", "--sigma-t", "0.01",
               "--sigma-s", "0.008,0.009,0.0095", "--pixel-pitch-mm", "0.2", "--size", "120x80",
               "--center", "50.5,40.25", "--seed", "1", "--out", str(out), "--json"])
    assert rc == 0
    assert out.exists() and (tmp_path / "frame.json").exists()
    doc = json.loads((tmp_path / "frame.json").read_text())
    assert doc["geometry"]["beam_center_px"] == [50.5, 40.25]
    assert doc["coefficients"]["B"] == {"sigma_t": 0.01, "sigma_s": 0.0095}
    assert doc["phase_spec"]["R"].startswith("2hg:")
    assert read_raw(out).shape == (80, 120)
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == [str(out)]
    rc = main(["synth-frame", "--phase", "hg:0.9", "--depth-mm", "50", "--sigma-t", "0.01", "--sigma-s",
               "0.02", "--size", "60x40", "--out", str(tmp_path / "bad.dng")])
    assert rc == 2, "σs > σt is refused with a clear error"
    assert "exceeds sigma_t" in capsys.readouterr().err


def test_mie_spec_is_evaluated_per_channel_wavelength() -> None:
    fs = synthesize_campaign_frame(phase="mie:d=0.6um,m=1.1", depth_mm=30.0, sigma_t=0.01, sigma_s=0.01,
                                   pixel_pitch_mm=0.5, size=(48, 40), seed=0)
    specs = fs.truth["phase_spec"]
    assert len(set(specs.values())) == 3, f"one wavelength per channel: {specs}"
    g = {c: fs.truth["phase"][c]["g"] for c in RGB}
    assert g["R"] != g["B"]


def test_all_orders_halo_adds_multiple_scattering_only_where_it_matters() -> None:
    """orders='all' adds the traced E_ms on top of the exact E1; 'auto' skips it for a thin medium."""
    import numpy as np

    from phasecat.pipelines.synth import synthesize_campaign_frame

    kw = dict(phase="hg:0.9", depth_mm=50.0, size=(200, 150), seed=1)
    single = synthesize_campaign_frame(sigma_t=0.01, sigma_s=0.009, orders="single", **kw).truth["profile"]
    every = synthesize_campaign_frame(sigma_t=0.01, sigma_s=0.009, orders="all", ms_photons=1_000_000, **kw)
    allp = every.truth["profile"]
    assert allp["source"].startswith("single_scattering+monte_carlo_ms")
    r = np.asarray(single["r_mm"])
    e1, e_all = np.asarray(single["irradiance"]["G"]), np.asarray(allp["irradiance"]["G"])
    far = (r > 3.0) & (r < 8.0)
    # σt·L = 0.5, albedo 0.9: multiple scattering is a sizeable, positive part of the halo off-axis.
    ratio = e_all[far] / e1[far]
    assert np.all(ratio > 1.02) and np.all(ratio < 2.0), ratio
    assert np.all(np.isfinite(every.irradiance))
    thin = synthesize_campaign_frame(sigma_t=1e-4, sigma_s=9e-5, orders="auto", **kw).truth["profile"]
    assert thin["source"].startswith("single_scattering (analytic"), thin["source"]
