"""Extraction over a grid of anisotropies and optical depths on small, fast frames: it never raises,
never returns NaN/Inf or a measured value ≤ 0, and a curve it cannot stand behind carries an error flag.

Grid: HG g ∈ {−0.5, 0, 0.3, 0.9, 0.99} × σt·L ∈ {0.001, 0.01, 0.1, 1}, albedo 0.9, L = 50 mm, a
300×200 frame of 0.2 mm pixels (the screen sees θ ≲ 22° along its short side), a 1/500–1/50–1/5 s
bracket, every scattering order in the halo (``orders="auto"``), the correction on ``auto`` with 20 000
photons per early trace.  At that size and photon count most cells are outside the method's accuracy
range, which is the point: the result must say so.  Per cell (see :func:`_check`):

* no exception; θ, p, σ, g and g_std finite; p ≥ 0 everywhere and > 0 wherever ``measured``;
* the diagnostics describe the table's measured range (count, θ_min, θ_max);
* a cell with no error-severity flag and no ``ms_undersampled`` warning (a multiple-scattering model with
  no photon path in most fitted bins, whose σ is not to be relied on) is right within its own σ: ≥ 90 %
  of the measured angles within 3σ of the truth and |g − g_true| ≤ 3·g_std + 0.01.  No accuracy is
  asserted for a cell flagged so.

HG −0.5 at σt·L = 0.01 and 0.1 (unmarked, with the CLI run) are the reported crash: the measured range
ends a few samples past the spot, no recorded scattering angle falls in it, and ``np.bincount`` of
that empty selection returned int64, into which the Jacobian's float sum could not be written.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from phasecat.pipelines import synth
from phasecat.pipelines.extract import extract_frame_set
from phasecat.pipelines.phase import HenyeyGreenstein
from phasecat.pipelines.photon.paths import PathSample
from phasecat.schemas import ChannelCoefficients, ExtractionOptions, ExtractionResult, RigCalibration

DEPTH, PITCH, SIZE, BEAM, ALBEDO, SEED = 50.0, 0.2, (300, 200), 0.5, 0.9, 1
EXPOSURES = (1 / 500, 1 / 50, 1 / 5)
#: Photons of the frame's multiple scattering, and of an early trace of the correction.
SYNTH_MS_PHOTONS, MS_PHOTONS = 200_000, 20_000
#: An unflagged cell: within COVERAGE_K σ at ≥ COVERAGE_MIN of the measured angles, g within 3·g_std + G_SLACK.
COVERAGE_K, COVERAGE_MIN, G_SLACK = 3.0, 0.9, 0.01
#: The one warning that says σ does not hold the result's error.
UNTRUSTED_WARNING = "ms_undersampled"

G_VALUES = (-0.5, 0.0, 0.3, 0.9, 0.99)
TAUS = (0.001, 0.01, 0.1, 1.0)
CRASH_CASES = {(-0.5, 0.01), (-0.5, 0.1)}
#: The slowest cells (σt·L = 1 for weakly forward and backward media: long paths, every iteration), ``slow``.
SLOW_CASES = {(-0.5, 1.0), (0.0, 1.0), (0.3, 1.0)}
GRID = [pytest.param(g, tau, marks=[pytest.mark.slow] if (g, tau) in SLOW_CASES else [], id=f"g{g:+}-tau{tau:g}")
        for g in G_VALUES for tau in TAUS]
assert not CRASH_CASES & SLOW_CASES


def _capture(tmp: Path, g: float, tau: float) -> tuple[list[Path], Path, RigCalibration, dict]:
    st = tau / DEPTH
    ss = ALBEDO * st
    fs = synth.synthesize_campaign_frame(
        phase=f"hg:{g}", depth_mm=DEPTH, sigma_t=st, sigma_s=ss, pixel_pitch_mm=PITCH, size=SIZE,
        center_px=(SIZE[0] / 2 - 0.3, SIZE[1] / 2 + 0.2), exposures_s=EXPOSURES, seed=SEED,
        beam_radius_mm=BEAM, orders="auto", ms_photons=SYNTH_MS_PHOTONS,
    )
    written = synth.write_frame_set(tmp / "frame.dng", fs)
    cal = RigCalibration(rig_id="stress", depth_mm=DEPTH, pixel_pitch_mm=PITCH, beam_radius_mm=BEAM)
    return list(written.frames), written.sidecar, cal, {"G": ChannelCoefficients(sigma_t=st, sigma_s=ss)}


def _check(res: ExtractionResult, g_true: float) -> str:
    """The assertions of the module docstring; returns the flags raised (for the failure messages)."""
    t = res.table("G")
    d = res.diagnostics[0]
    th, p = t.theta_array(), t.values_array()
    sig = np.asarray(t.sigma, float)
    m = np.asarray(t.measured, bool)
    flags = sorted(f"{f.code}:{f.severity}" for f in res.quality_flags)
    where = f"flags {flags}"
    assert np.all(np.isfinite(th)) and np.all(np.isfinite(p)) and np.all(np.isfinite(sig)), where
    assert math.isfinite(t.g) and (d.g_std is None or math.isfinite(d.g_std)), where
    assert np.all(p >= 0.0) and np.all(sig >= 0.0), where
    assert m.sum() >= 4 and np.all(p[m] > 0.0), f"measured values ≤ 0: {p[m][p[m] <= 0]}; {where}"
    assert d.n_measured == int(m.sum()), f"diagnostics say {d.n_measured} measured angles, the table {m.sum()}"
    assert d.theta_min == pytest.approx(th[m][0]) and d.theta_max == pytest.approx(th[m][-1]), where
    if not any(f.severity == "error" or f.code == UNTRUSTED_WARNING for f in res.quality_flags):
        truth = HenyeyGreenstein(g_true).pdf(th)
        inside = float(np.mean(np.abs(p[m] - truth[m]) <= COVERAGE_K * sig[m]))
        assert inside >= COVERAGE_MIN, f"no error flag but within {COVERAGE_K}σ at {100 * inside:.0f} %; {where}"
        g_std = float(d.g_std or 0.0)
        assert abs(t.g - g_true) <= 3 * g_std + G_SLACK, f"no error flag but g {t.g:.4f} (±{g_std:.4f}); {where}"
    return where


@pytest.mark.parametrize(("g", "tau"), GRID)
def test_grid_never_raises_and_flags_what_it_cannot_trust(g: float, tau: float, tmp_path: Path) -> None:
    frames, _, cal, coef = _capture(tmp_path, g, tau)
    res = extract_frame_set(frames, calibration=cal, coefficients=coef,
                            options=ExtractionOptions(ms_correction="auto", channels=["G"], ms_photons=MS_PHOTONS))
    print(f"HG {g:+} σt·L {tau:g}: {_check(res, g)}")


@pytest.mark.parametrize(("g", "tau"), sorted(CRASH_CASES))
def test_reported_cases_with_the_correction_forced_on(g: float, tau: float, tmp_path: Path) -> None:
    frames, _, cal, coef = _capture(tmp_path, g, tau)
    res = extract_frame_set(frames, calibration=cal, coefficients=coef,
                            options=ExtractionOptions(ms_correction="on", channels=["G"], ms_photons=MS_PHOTONS))
    rep = res.diagnostics[0].ms_correction
    assert rep is not None and rep.applied
    _check(res, g)
    # a backward medium on this frame: the measured range ends within a few degrees of the spot and
    # the level rests on the fill; the result says so with an error flag
    assert any(f.severity == "error" for f in res.quality_flags)


def test_cli_on_a_reported_case(tmp_path: Path) -> None:
    """``phasecat extract`` on HG −0.5, σt·L = 0.1: exit 0, and 3 with ``--strict`` (it raises error
    flags), a result file either way, no traceback."""
    tau = 0.1
    frames, _, _, _ = _capture(tmp_path, -0.5, tau)
    base = [sys.executable, "-m", "phasecat.services.cli", "extract", *map(str, frames), "--depth-mm", str(DEPTH),
            "--pixel-pitch-mm", str(PITCH), "--beam-radius-mm", str(BEAM), "--sigma-t", str(tau / DEPTH),
            "--sigma-s", str(ALBEDO * tau / DEPTH), "--channels", "G", "--ms-correction", "on",
            "--option", f"ms_photons={MS_PHOTONS}", "--no-progress"]
    for extra, rc in (([], 0), (["--strict"], 3)):
        out = tmp_path / f"result{len(extra)}.json"
        run = subprocess.run([*base, "--out", str(out), *extra], capture_output=True, text=True, timeout=300)
        assert run.returncode == rc, f"{extra}: exit {run.returncode}\n{run.stderr}"
        assert "Traceback" not in run.stderr + run.stdout, run.stderr
        res = ExtractionResult.model_validate(json.loads(out.read_text()))
        assert any(f.severity == "error" for f in res.quality_flags)


def _paths(event_theta: list[float], path_of_event: list[int]) -> PathSample:
    hg = HenyeyGreenstein(0.5)
    th = np.asarray(event_theta, float)
    n_paths = 2
    return PathSample(
        r_edges_mm=np.linspace(0.0, 10.0, 6), photons=100, path_bin=np.array([1, 3][:n_paths], np.int32),
        path_weight=np.array([0.5, 0.2]), path_order=np.array([2, 3], np.int32),
        path_batch=np.array([0, 1], np.int16), event_path=np.asarray(path_of_event, np.int32), event_theta=th,
        sim_pdf=np.asarray(hg.pdf(th), float), phase=hg,
    )


def test_paths_tallies_of_an_empty_selection_are_float_zeros() -> None:
    """No recorded angle inside the fitted θ range (the reported crash), and no path at all."""
    nodes = np.linspace(0.0, 0.05, 6)
    ps = _paths([0.5, 0.6, 0.7, 0.8, 0.9], [0, 0, 1, 1, 1])
    H, C = ps.jacobian(nodes, HenyeyGreenstein(0.3), theta_range=(0.0, 0.05), extend_ends=True)
    assert H.dtype == np.float64 and H.shape == (5, nodes.size)
    # every event lies beyond the range: it enters the last node only, as h = p(θ)/p(θ_end)
    assert np.all(H[:, :-1] == 0.0) and H[1, -1] > 0.0 and H[3, -1] > 0.0
    empty = PathSample(
        r_edges_mm=np.linspace(0.0, 10.0, 6), photons=100, path_bin=np.zeros(0, np.int32),
        path_weight=np.zeros(0), path_order=np.zeros(0, np.int32), path_batch=np.zeros(0, np.int16),
        event_path=np.zeros(0, np.int32), event_theta=np.zeros(0), sim_pdf=np.zeros(0), phase=HenyeyGreenstein(0.5),
    )
    r = empty.ratios(HenyeyGreenstein(0.3))
    E, E_se = empty.irradiance(ratios=r)
    H, C = empty.jacobian(nodes, HenyeyGreenstein(0.3), ratios=r, extend_ends=True)
    for a, shape in ((r, (0,)), (E, (5,)), (E_se, (5,)), (H, (5, nodes.size)), (C, (5,))):
        assert a.dtype == np.float64 and a.shape == shape and np.all(a == 0.0)
    assert empty.effective_fraction(r) == 0.0
