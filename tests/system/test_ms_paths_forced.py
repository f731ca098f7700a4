"""Forced path traces and joined path samples (the fit's lean photon schedule): the same E_ms as the
OpenCL kernel's analogue tally, many more paths per photon in a thin medium, and the extract-1.3.0
schedule still selectable."""

from __future__ import annotations

import math

import numpy as np
import pytest

from phasecat.pipelines.extract.ms import schedule
from phasecat.pipelines.phase import HenyeyGreenstein, TwoLobeHG
from phasecat.pipelines.photon import Beam, Medium, SlabScene, simulate
from phasecat.pipelines.photon.paths import trace_paths
from phasecat.pipelines.photon.reference import run_reference
from phasecat.testing.dense import assert_within_mc_noise, paths_against_kernel


def _scene(phase: object, *, tau: float, albedo: float, n_medium: float = 1.33, L: float = 30.0,
           n_below: float | None = None) -> SlabScene:
    return SlabScene(depth_mm=L, media=(Medium("R", tau / L, albedo * tau / L, phase),), n_above=1.0,
                     n_medium=n_medium, n_below=n_medium if n_below is None else n_below,
                     beam=Beam("tophat", 0.5), r_max_mm=L * math.tan(math.radians(65.0)), bins=40)


@pytest.mark.parametrize("tau,albedo", [(0.36, 0.67), (1.0, 0.95)])
def test_forced_paths_match_the_opencl_tally(tau: float, albedo: float) -> None:
    """Forced paths' E_ms against the kernel's analogue order-≥2 tally, per annulus within the noise."""
    sc = _scene(TwoLobeHG(0.9, 0.8, -0.2), tau=tau, albedo=albedo)
    ps, _, _ = paths_against_kernel(sc, forced=True)
    assert np.all(ps.path_order >= 2)


def test_forcing_gives_more_paths_and_less_noise_per_photon_in_a_thin_medium() -> None:
    sc = _scene(TwoLobeHG(0.9, 0.8, -0.2), tau=0.36, albedo=0.67)
    plain = trace_paths(sc, sc.media[0], photons=100_000, seed=4)
    forced = trace_paths(sc, sc.media[0], photons=100_000, seed=4, forced=True)
    assert forced.path_weight.size > 5 * plain.path_weight.size
    _, se_plain = plain.irradiance()
    _, se_forced = forced.irradiance()
    inner = slice(0, 20)
    assert float(np.median(se_forced[inner] / se_plain[inner])) < 0.5


def test_joined_paths_reweight_like_a_direct_trace() -> None:
    """Paths of HG 0.85 joined to paths of HG 0.92 (other photons), reweighted to HG 0.9: the E_ms of
    a direct HG 0.9 run; the joined sample counts the photons of both."""
    sc_a = _scene(HenyeyGreenstein(0.85), tau=1.0, albedo=0.95)
    sc_b = _scene(HenyeyGreenstein(0.92), tau=1.0, albedo=0.95)
    a = trace_paths(sc_a, sc_a.media[0], photons=150_000, seed=5, forced=True)
    b = trace_paths(sc_b, sc_b.media[0], photons=150_000, seed=5, first_index=150_000, forced=True)
    joined = a.extended(b)
    assert joined.photons == 300_000
    assert joined.path_weight.size == a.path_weight.size + b.path_weight.size
    target = HenyeyGreenstein(0.9)
    e, se = joined.irradiance(target)
    ref = simulate(_scene(target, tau=1.0, albedo=0.95), photons=3_000_000, seed=13, engine="mc").channels[0]
    assert_within_mc_noise((e - ref.radial[2]) / np.hypot(se, ref.radial_stderr[2]))
    with pytest.raises(ValueError, match="phase = None"):
        joined.jacobian(np.linspace(0.01, 0.5, 10), extend_ends=True)


def test_forcing_refuses_a_reflecting_bottom() -> None:
    sc = _scene(HenyeyGreenstein(0.9), tau=1.0, albedo=0.95, n_below=1.0)
    with pytest.raises(ValueError, match="force_order2"):
        run_reference(sc, sc.media[0], photons=1000, seed=1, force_order2=True)


def test_the_legacy_schedule_stays_selectable() -> None:
    assert schedule.current() is schedule.LEAN and schedule.LEAN.forced and not schedule.LEGACY.forced
    with schedule.use_schedule(schedule.LEGACY):
        assert schedule.current() is schedule.LEGACY
    assert schedule.current() is schedule.LEAN
    with pytest.raises(ValueError, match="schedule = 'legacy'"):
        with schedule.use_schedule("legacy"):  # type: ignore[arg-type]
            pass


def test_a_schedule_holds_for_its_own_thread_only() -> None:
    import threading

    seen: list[object] = []
    with schedule.use_schedule(schedule.LEGACY):
        t = threading.Thread(target=lambda: seen.append(schedule.current()))
        t.start()
        t.join()
        assert schedule.current() is schedule.LEGACY
    assert seen == [schedule.LEAN]


def test_dense_media_and_small_budgets_keep_the_legacy_schedule() -> None:
    assert schedule.for_medium(0.2, 400_000) is schedule.LEAN
    assert schedule.for_medium(0.95, 400_000) is schedule.LEGACY
    assert schedule.for_medium(0.2, 20_000) is schedule.LEGACY  # too few photons for a scout
    with schedule.use_schedule(schedule.LEGACY):
        assert schedule.for_medium(0.2, 400_000) is schedule.LEGACY
