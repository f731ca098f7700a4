"""Optically thick scenes: the event cap (stopped weight tallied and reported), the diffusion answer of
``engine="auto"``, the CLI's refusal of unbounded or very long runs, and σs = 0 in the extraction."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from phasecat.pipelines.photon import Medium, SlabScene, simulate
from phasecat.pipelines.photon.analytic import diffusion_slab
from phasecat.services.cli import main
from tests.support.photon import require_opencl

_TALLY_SUM = ("diffuse_reflectance", "unscattered_transmittance", "diffuse_transmittance", "absorbed", "truncated")


@pytest.fixture(scope="module", autouse=True)
def _opencl() -> None:
    require_opencl()


def _thick(st: float = 1e4, L: float = 0.2) -> SlabScene:
    return SlabScene.uniform(depth_mm=L, sigma_t=st, sigma_s=st, phase="hg:0.9", channels=("G",), bins=10)


@pytest.mark.parametrize("backend", ["opencl", "numpy"])
def test_event_cap_stops_random_walks_and_reports_them(backend: str) -> None:
    """σt·L = 2000 at albedo 1 with a cap of 300 events: many photons are stopped; their weight is the
    'truncated' tally, the energy balance still closes, and the reason says how much was stopped."""
    out = simulate(_thick(), photons=4000 if backend == "numpy" else 20_000, seed=2, engine="mc",
                   max_events=300, backend=backend)  # type: ignore[arg-type]
    t = out.channels[0].tallies
    assert t["truncated"].value > 0.01
    total = sum(t[k].value for k in _TALLY_SUM)
    assert total == pytest.approx(1.0, abs=2e-5)
    assert "stopped" in out.engine_reason and "truncated" in out.engine_reason


def test_event_cap_agrees_between_engines() -> None:
    """The kernel and the float64 reference tracer stop the same fraction of the weight (same cap)."""
    a = simulate(_thick(2e3), photons=40_000, seed=3, engine="mc", max_events=200).channels[0].tallies
    b = simulate(_thick(2e3), photons=8000, seed=4, engine="mc", max_events=200, backend="numpy").channels[0].tallies
    for k in ("truncated", "diffuse_reflectance"):
        assert abs(a[k].value - b[k].value) < 4 * math.hypot(a[k].stderr, b[k].stderr), k


def test_auto_answers_an_optically_thick_scene_at_once() -> None:
    """σt = σs = 1e9 mm⁻¹ at 0.2 mm: no Monte Carlo, the diffusion answer, said in the result."""
    out = simulate(_thick(1e9), photons=10_000, seed=1)
    assert out.engine == "analytic" and out.photons == 0
    assert out.engine_reason.startswith("diffusion model")
    t = out.channels[0].tallies
    assert t["diffuse_reflectance"].value == pytest.approx(1.0, abs=1e-6)
    assert t["unscattered_transmittance"].value == 0.0
    doc = out.to_schema()
    assert doc.engine_reason is not None and "diffusion" in doc.engine_reason


@pytest.mark.parametrize("albedo", [1.0, 0.99])
def test_diffusion_model_against_monte_carlo(albedo: float) -> None:
    """Reduced optical depth 20 (σs(1 − g)L): diffusion R within 0.03 and T within 0.02 of the beam of
    Monte Carlo (the diffusion approximation is about 5 % low in R at a reduced albedo of 0.9)."""
    st = 100.0
    scene = SlabScene.uniform(depth_mm=2.0, sigma_t=st, sigma_s=albedo * st, phase="hg:0.9", channels=("G",), bins=4)
    mc = simulate(scene, photons=200_000, seed=5, engine="mc").channels[0].tallies
    d = diffusion_slab(Medium("G", st, albedo * st, "hg:0.9"), 2.0)
    assert abs(d.reflectance - mc["diffuse_reflectance"].value) < 0.03
    assert abs(d.transmittance - mc["diffuse_transmittance"].value) < 0.02


def test_cli_refuses_infinite_photons(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--depth-mm", "1", "--sigma-t", "1", "--sigma-s", "1", "--photons", "inf"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "finite" in err and "Traceback" not in err


def test_cli_asks_before_a_run_of_hours(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["simulate", "--depth-mm", "1", "--sigma-t", "1", "--sigma-s", "0.9", "--photons", "1e12",
               "--channels", "G", "--no-progress"])
    assert rc != 0
    err = capsys.readouterr().err
    assert "--yes" in err and " h " in err and "Traceback" not in err


def test_extract_flags_zero_coefficients(tmp_path: Path) -> None:
    from phasecat.pipelines.extract import extract_frame_set
    from phasecat.schemas import Channel, ChannelCoefficients, ExtractionOptions
    from phasecat.testing.captures import make_capture

    cap = make_capture(tmp_path, phase="hg:0.9", tau=0.05, size=(400, 300), center=(200.5, 150.5), seed=3)
    zero = {Channel(c): ChannelCoefficients(sigma_t=0.0, sigma_s=0.0) for c in "RGB"}
    res = extract_frame_set(cap.frames, calibration=cap.calibration, coefficients=zero,
                            options=ExtractionOptions(channels=["G"]))
    flags = {f.code: f for f in res.quality_flags}
    assert "no_scattering" in flags and flags["no_scattering"].severity == "error"
    assert np.all(np.isfinite(res.table("G").values_array()))
