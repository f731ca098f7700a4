"""``phasecat simulate``, engine selection, adaptive stopping and the result message."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from phasecat.pipelines.photon import Medium, SlabScene, choose_engine, simulate, simulated_profiles
from phasecat.services.cli import main
from tests.support.photon import pull, require_opencl


@pytest.fixture(scope="module", autouse=True)
def _opencl(opencl_device: str) -> None:
    require_opencl()


def test_cli_writes_a_simulation_result(tmp_path: Path) -> None:
    out = tmp_path / "result.json"
    rc = main(["simulate", "--depth-mm", "0.2", "--sigma-t", "10", "--sigma-s", "9", "--phase", "hg:0.75",
               "--photons", "2e5", "--seed", "1", "--bins", "20", "--out", str(out), "--no-progress"])
    assert rc == 0
    doc = json.loads(out.read_text())
    for key in ("photons", "wall_seconds", "photons_per_second", "device", "seed", "channels"):
        assert key in doc, key
    assert doc["photons"] == 200_000, "identical R, G, B channels are simulated once"
    assert doc["seed"] == 1 and doc["engine"] == "mc"
    assert [c["channel"] for c in doc["channels"]] == ["R", "G", "B"]
    g = doc["channels"][1]
    assert sorted(g["shared_with"]) == ["B", "R"]
    for t in ("specular_reflectance", "diffuse_reflectance", "unscattered_transmittance", "diffuse_transmittance",
              "absorbed"):
        assert set(g["tallies"][t]) == {"value", "stderr"}
    radial = g["radial"]
    assert len(radial["r_edges_mm"]) == 21
    for k in ("order0", "order1", "order_ms", "order0_stderr", "order1_stderr", "order_ms_stderr"):
        assert len(radial[k]) == 20
    rd = g["tallies"]["diffuse_reflectance"]
    assert abs(pull(rd["value"], rd["stderr"], 0.09739)) < 3.5
    # the radial tally integrates to the transmitted power inside r_max
    edges = np.asarray(radial["r_edges_mm"])
    area = math.pi * np.diff(edges**2)
    binned = float(np.sum((np.asarray(radial["order0"]) + radial["order1"] + np.asarray(radial["order_ms"])) * area))
    tt = g["tallies"]["unscattered_transmittance"]["value"] + g["tallies"]["diffuse_transmittance"]["value"]
    assert 0.5 * tt < binned <= tt + 1e-9


def test_cli_per_channel_coefficients_and_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "rgb.json"
    rc = main(["simulate", "--depth-mm", "1", "--sigma-t", "1,2,3", "--sigma-s", "0.5,1,1.5", "--phase", "hg:0.8",
               "--photons", "5e4", "--engine", "mc", "--channels", "R,B", "--out", str(out), "--no-progress"])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert [c["channel"] for c in doc["channels"]] == ["R", "B"]
    assert doc["photons"] == 100_000
    tu = {c["channel"]: c["tallies"]["unscattered_transmittance"]["value"] for c in doc["channels"]}
    assert tu["R"] > tu["B"]
    rc = main(["simulate", "--depth-mm", "1", "--sigma-t", "1", "--sigma-s", "2", "--photons", "10"])
    assert rc == 2
    assert "exceeds sigma_t" in capsys.readouterr().err


def test_auto_engine_skips_monte_carlo_for_thin_media_and_says_why() -> None:
    thin = SlabScene(depth_mm=5.0, media=(Medium("G", 0.002, 0.0018, "hg:0.9"),), bins=20, r_max_mm=5.0)
    engine, reason = choose_engine(thin)
    assert engine == "analytic" and "below the threshold" in reason
    out = simulate(thin, photons=1000, seed=1)
    assert out.engine == "analytic" and out.photons == 0
    c = out.channel("G")
    assert c.tallies["unscattered_transmittance"].value == pytest.approx(math.exp(-0.01), rel=1e-12)
    thick = SlabScene(depth_mm=0.2, media=(Medium("G", 10.0, 9.0, "hg:0.75"),))
    assert choose_engine(thick)[0] == "mc"
    # mismatched boundaries are never approximated by the matched-slab model
    mism = SlabScene(depth_mm=5.0, media=thin.media, n_medium=1.33)
    assert choose_engine(mism)[0] == "mc"


@pytest.mark.parametrize("phase", ["hg:0.7", "hg:0.0"])
def test_analytic_engine_and_multiple_scattering_estimate_agree_with_monte_carlo(phase: str) -> None:
    from phasecat.pipelines.photon.analytic import single_scattering

    med = Medium("G", 0.02, 0.018, phase)
    scene = SlabScene(depth_mm=2.0, media=(med,), bins=10, r_max_mm=2.0)
    ss = single_scattering(med, 2.0)
    an = simulate(scene, engine="analytic").channel("G")
    mc = simulate(scene, photons=2_000_000, seed=3, engine="mc").channel("G")
    escaped_ms = 0.0
    for t in ("diffuse_reflectance", "unscattered_transmittance", "diffuse_transmittance"):
        a, m = an.tallies[t], mc.tallies[t]
        # MC holds orders ≥ 2 as well: it may exceed the analytic value by the multiple scattering
        assert m.value > a.value - 4 * m.stderr, (t, a, m)
        assert m.value - a.value < 4 * m.stderr + ss.ms_ratio * ss.scattered_once, (t, a, m)
        escaped_ms += m.value - a.value
    # the estimate that drives engine="auto" is close to the multiple scattering MC measures
    measured = escaped_ms / (ss.reflected_once + ss.transmitted_once)
    assert 0.6 * ss.ms_ratio < measured < 1.4 * ss.ms_ratio, (measured, ss.ms_ratio)


def test_adaptive_stopping_reaches_the_target() -> None:
    scene = SlabScene(depth_mm=0.2, media=(Medium("G", 10.0, 9.0, "hg:0.75"),), bins=10)
    out = simulate(scene, photons=20_000, seed=1, engine="mc", target_rel_error=0.004)
    c = out.channel("G")
    for t in ("diffuse_reflectance", "diffuse_transmittance"):
        v = c.tallies[t]
        assert v.stderr / v.value <= 0.004, (t, v)
    assert out.photons > 20_000
    assert "adaptive" in out.engine_reason
    capped = simulate(scene, photons=20_000, seed=1, engine="mc", target_rel_error=1e-5, max_photons=60_000)
    assert capped.photons == 60_000


def test_simulated_profiles_feed_the_frame_writer() -> None:
    scene = SlabScene(depth_mm=1.0, media=(Medium("R", 2.0, 1.8, "hg:0.9"), Medium("G", 2.0, 1.8, "hg:0.9")),
                      bins=25, r_max_mm=2.0)
    profiles = simulated_profiles(scene, photons=200_000, seed=2)
    assert set(profiles) == {"R", "G"}
    p = profiles["R"]
    edges, values = p.as_arrays()
    assert edges.shape == (26,) and values.shape == (25,)
    assert np.all(values >= 0) and values[0] > values[-1]
    # callable form: linear between bin centres, zero beyond the last edge
    centres = 0.5 * (edges[1:] + edges[:-1])
    assert np.allclose(p(centres), values)
    assert p(np.array([3.0]))[0] == 0.0
    from phasecat.pipelines.synth import RadialProfile

    RadialProfile.from_arrays(edges, values)  # accepted by the synthetic-frame writer
