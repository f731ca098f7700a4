"""Dense media on a rig with a diffusing-screen response T(θ): the multiple-scattering fit models T in
every term (kernel columns × T at the nodes, every recorded path × T at its screen incidence angle,
the parametric start's forward model).

The reference tracer's T-weighted annulus tally is checked against the OpenCL kernel's (independent
photons, within Monte Carlo noise); an all-orders frame with T(θ) = 1 − 0.3 sin²θ at σt·L = 1 is
extracted with the true T (targets of the dense fit) and with T = 1 (clearly worse at large angles).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from phasecat.pipelines import synth
from phasecat.pipelines.calibration.response import parse_screen_response, screen_weight_table
from phasecat.pipelines.extract import extract_frame_set
from phasecat.pipelines.phase import HenyeyGreenstein
from phasecat.pipelines.photon import Beam, Medium, SlabScene
from phasecat.pipelines.photon.paths import trace_paths
from phasecat.pipelines.photon.reference import run_reference
from phasecat.schemas import Channel, ChannelCoefficients, ExtractionOptions, RigCalibration
from phasecat.testing.captures import Capture
from phasecat.testing.dense import assert_within_mc_noise, paths_against_kernel, shape_errors

RESPONSE = "1-0.3sin2"
L = 50.0


def _weights() -> tuple[float, ...]:
    fn, _ = parse_screen_response(RESPONSE)
    return screen_weight_table(fn)


def _scene(screen: tuple[float, ...] | None, *, r_max_mm: float = 100.0, bins: int = 40) -> SlabScene:
    return SlabScene(depth_mm=L, media=(Medium("G", 1.0 / L, 0.95 / L, HenyeyGreenstein(0.9)),), n_above=1.0,
                     n_medium=1.0, n_below=1.0, beam=Beam("tophat", 0.5), r_max_mm=r_max_mm, bins=bins,
                     screen_response=screen)


def test_reference_tally_weights_like_the_opencl_kernel() -> None:
    """Order ≥ 2 and order 1 annulus tallies with T (float64 reference and its recorded paths against
    the float32 kernel, independent photons): within 4.5 combined standard errors, χ²/bin near 1; and
    the weighting is visible (the T-weighted paths fall below the unweighted ones at large r)."""
    sc = _scene(_weights(), r_max_mm=L * math.tan(math.radians(70.0)))
    _, e, ref = paths_against_kernel(sc)
    # the same tally without the recorder, order 1 included (its incidence is its scattering angle)
    tal = run_reference(sc, sc.media[0], photons=300_000, seed=3)
    e_ref, se_ref = tal.radial_irradiance(sc.r_edges_mm)
    for order in (1, 2):
        use = ref.radial[order] > 0
        zz = (e_ref[order] - ref.radial[order]) / np.hypot(se_ref[order], ref.radial_stderr[order])
        assert use.sum() >= 30
        assert_within_mc_noise(zz[use], order)
    # unweighted paths of the same photons: T < 1 off the normal, so the weighted sum is smaller, and
    # by about T at the single-scattering angle far out
    ps1 = trace_paths(_scene(None, r_max_mm=sc.r_max_mm), sc.media[0], photons=300_000, seed=3)
    e1, _ = ps1.irradiance()
    assert np.all(e <= e1 * (1 + 1e-12))
    far = slice(30, 40)
    assert float(np.sum(e[far]) / np.sum(e1[far])) < 0.85


def test_unit_response_is_bit_identical() -> None:
    """A screen response of T ≡ 1 multiplies every screen weight by exactly 1: the reference tally and
    the recorded paths equal those of no response, bit for bit."""
    a = run_reference(_scene(None), _scene(None).media[0], photons=40_000, seed=2)
    b = run_reference(_scene((1.0, 1.0)), _scene(None).media[0], photons=40_000, seed=2)
    np.testing.assert_array_equal(a.radial, b.radial)
    np.testing.assert_array_equal(a.scalars, b.scalars)
    pa = trace_paths(_scene(None), _scene(None).media[0], photons=40_000, seed=2)
    pb = trace_paths(_scene((1.0, 1.0)), _scene(None).media[0], photons=40_000, seed=2)
    np.testing.assert_array_equal(pa.path_weight, pb.path_weight)
    np.testing.assert_array_equal(pa.event_theta, pb.event_theta)


def _capture(tmp: Path) -> Capture:
    """σt·L = 1, albedo 0.95, HG 0.9 at L = 50 mm; a 200 mm × 150 mm screen at 0.5 mm pitch (coarse)."""
    st, ss, pitch, size = 1.0 / L, 0.95 / L, 0.5, (400, 300)
    fs = synth.synthesize_campaign_frame(
        phase="hg:0.9", depth_mm=L, sigma_t=st, sigma_s=ss, pixel_pitch_mm=pitch, size=size,
        center_px=(0.5 * size[0] + 0.3, 0.5 * size[1] - 0.2), exposures_s=(1 / 25,), seed=5, beam_radius_mm=0.5,
        orders="all", ms_photons=4_000_000, ms_seed=99, screen_response=RESPONSE,
    )
    written = synth.write_frame_set(tmp / "frame.dng", fs)
    true_cal = RigCalibration.model_validate(fs.truth["calibration"])
    assert true_cal.screen_response is not None
    cal = RigCalibration(rig_id="test", depth_mm=L, pixel_pitch_mm=pitch, beam_radius_mm=0.5, read_noise_dn=2.0,
                         gain_e_per_dn=3.0, screen_response=true_cal.screen_response)
    coef = {Channel(c): ChannelCoefficients(sigma_t=st, sigma_s=ss) for c in "RGB"}
    return Capture(list(written.frames), written.sidecar, fs.truth, cal, coef)


@pytest.fixture(scope="module")
def capture(tmp_path_factory: pytest.TempPathFactory) -> Capture:
    return _capture(tmp_path_factory.mktemp("dense_screen"))


OPTIONS = ExtractionOptions(ms_correction="on", channels=["G"])


def test_dense_fit_with_screen_response(capture: Capture) -> None:
    """With the true T: converged, shape error over the measured 5°–55° ≤ 3 % median and ≤ 8 % p90.
    With T = 1 (no response in the calibration) the same frame is off by the missing T at large
    angles: the error at 40°–55° is several times the calibrated one."""
    cap = capture
    res = extract_frame_set(cap.frames, calibration=cap.calibration, coefficients=cap.coefficients, options=OPTIONS)
    rep = res.diagnostics[0].ms_correction
    err = shape_errors(res, cap, "G", range_deg=(5.0, 55.0))
    msg = f"{err}, history {rep.history}, {rep.reason}"
    assert rep.applied and rep.converged, msg
    assert err["finite"] and err["min_measured"] > 0 and err["n"] >= 30, msg
    assert err["median"] <= 0.03 and err["p90"] <= 0.08, msg

    flat = cap.calibration.model_copy(update={"screen_response": None})
    res1 = extract_frame_set(cap.frames, calibration=flat, coefficients=cap.coefficients, options=OPTIONS)
    big_true, big_flat = _large_angle_error(res, cap), _large_angle_error(res1, cap)
    assert big_flat > max(3.0 * big_true, 0.05), (big_true, big_flat, shape_errors(res1, cap, "G", (5.0, 55.0)))


def test_unit_response_extraction_is_bit_identical(capture: Capture) -> None:
    """A calibration whose T ≡ 1 gives the curve, σ and multiple-scattering report of no response bit
    for bit (kernel columns, path weights and the kernel's tally are multiplied by exactly 1)."""
    cap = capture
    sr = cap.calibration.screen_response
    assert sr is not None
    unit = sr.model_copy(update={"values": [1.0] * len(sr.values), "model": "unit"})
    out = []
    for resp in (None, unit):
        cal = cap.calibration.model_copy(update={"screen_response": resp})
        res = extract_frame_set(cap.frames, calibration=cal, coefficients=cap.coefficients, options=OPTIONS)
        t = res.table("G")
        out.append((t.values_array(), np.asarray(t.sigma, float), res.diagnostics[0].ms_correction))
    np.testing.assert_array_equal(out[0][0], out[1][0])
    np.testing.assert_array_equal(out[0][1], out[1][1])
    assert out[0][2] == out[1][2]
    assert out[0][2].converged


def _large_angle_error(result: Any, cap: Capture) -> float:
    """Median |α·p/p_true − 1| over the measured 40°–55°, α the best scale over the measured 5°–55°."""
    t = result.table("G")
    th = t.theta_array()
    deg = np.degrees(th)
    m = np.asarray(t.measured, bool)
    use = m & (deg >= 5.0) & (deg <= 55.0)
    q = t.values_array()[use] / cap.truth_model("G").pdf(th[use])
    alpha = float(np.sum(q) / np.sum(q * q))
    far = deg[use] >= 40.0
    assert far.sum() >= 5, deg[use]
    return float(np.median(np.abs(alpha * q[far] - 1.0)))
