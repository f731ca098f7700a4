"""Extraction accuracy on synthetic DNG captures with known truth (read back through LibRaw).

Frames: 800×600 Bayer DNGs, 0.1 mm pixels on the screen, L = 50 mm (θmax ≈ 45°), beam off-centre,
shot + read noise, 14-bit clipping, the gain chosen so the spot saturates (single exposure) or a
bracket that records it.  Tolerances are stated in each assertion.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from phasecat.pipelines.extract import extract_frame_set
from phasecat.pipelines.extract.kernel import annulus_kernel
from phasecat.schemas import EstimatorMethod, ExtractionOptions, ExtractionResult
from phasecat.testing.captures import Capture, errors, make_capture, rms

#: The inverse estimate must lie within 3σ of the truth at ≥ 95 % of measured angles (σ is the stated 1σ).
COVERAGE_K = 3.0
COVERAGE_MIN = 0.95
#: ... and its rms relative error over the measured range must be ≥ 5× below the paper estimator's.
IMPROVEMENT_MIN = 5.0

CASES = [
    # (phase spec, σt·L, seed, centre px)
    ("hg:0.8", 0.05, 11, (452.3, 268.6)),
    ("hg:0.95", 0.25, 12, (371.8, 322.4)),
    ("2hg:0.85,0.95,0.4", 0.5, 13, (430.5, 250.2)),
    ("mie:d=0.8um,m=1.1,sigma=0.4", 1.0, 14, (465.1, 300.9)),  # milk-like fat globules, per-channel Mie
]


@pytest.fixture(scope="module")
def captures(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Capture, ExtractionResult, ExtractionResult]]:
    out = {}
    for spec, tau, seed, center in CASES:
        d = tmp_path_factory.mktemp("cap")
        cap = make_capture(d, phase=spec, tau=tau, seed=seed, center=center)
        res = {
            m: extract_frame_set(
                cap.frames, calibration=cap.calibration, coefficients=cap.coefficients,
                options=ExtractionOptions(method=m, ms_correction="off", ms_uncorrected_bias="ignore"),
            )
            for m in (EstimatorMethod.PAPER, EstimatorMethod.INVERSE)
        }
        out[f"{spec}@{tau}"] = (cap, res[EstimatorMethod.PAPER], res[EstimatorMethod.INVERSE])
    return out


@pytest.mark.parametrize("case", [f"{c[0]}@{c[1]}" for c in CASES])
def test_inverse_within_uncertainty_and_better_than_paper(case: str, captures: dict) -> None:
    cap, paper, inverse = captures[case]
    for ch in ("R", "G", "B"):
        ei = errors(inverse, cap, ch)
        ep = errors(paper, cap, ch)
        assert float(ei["theta_max_deg"]) >= 30.0, f"{case} {ch}: θmax {float(ei['theta_max_deg']):.1f}° < 30°"
        inside = float(np.mean(np.abs(ei["z"]) <= COVERAGE_K))
        assert inside >= COVERAGE_MIN, (
            f"{case} {ch}: inverse within {COVERAGE_K}σ at {100 * inside:.1f} % of measured angles "
            f"(need ≥ {100 * COVERAGE_MIN:.0f} %)"
        )
        ratio = rms(ep["rel"]) / rms(ei["rel"])
        assert ratio >= IMPROVEMENT_MIN, (
            f"{case} {ch}: rms error inverse {rms(ei['rel']):.4f} vs paper {rms(ep['rel']):.4f} "
            f"(ratio {ratio:.1f} < {IMPROVEMENT_MIN})"
        )
        # the shape alone (the paper's own Eq. 10 scale fitted to the truth) must also be better
        lr_p = np.log(np.clip(1 + ep["rel"], 1e-6, None))
        lr_i = np.log(np.clip(1 + ei["rel"], 1e-6, None))
        shape_p = rms(lr_p - np.mean(lr_p))
        shape_i = rms(lr_i - np.mean(lr_i))
        assert shape_p / shape_i >= IMPROVEMENT_MIN, (
            f"{case} {ch}: shape error (rms log, best scale) inverse {shape_i:.4f} vs paper {shape_p:.4f}"
        )


def test_uncertainty_is_not_inflated(captures: dict) -> None:
    """Honest both ways: pooled over all cases, the truth lies inside 2σ at ≥ 95 % of angles, and the
    stated σ is small (median relative σ ≤ 3 %, so coverage does not come from vague error bars)."""
    z, rel_sigma = [], []
    for cap, _paper, inverse in captures.values():
        for ch in ("R", "G", "B"):
            e = errors(inverse, cap, ch)
            z.append(e["z"])
            t = inverse.table(ch)
            m = np.asarray(t.measured, bool)
            rel_sigma.append(np.asarray(t.sigma)[m] / t.values_array()[m])
    zz = np.concatenate(z)
    within2 = float(np.mean(np.abs(zz) <= 2.0))
    assert within2 >= 0.95, f"pooled coverage at 2σ {100 * within2:.1f} % < 95 %"
    med = float(np.median(np.concatenate(rel_sigma)))
    assert med <= 0.03, f"median relative σ {100 * med:.2f} % > 3 %"


def test_result_contract(captures: dict) -> None:
    """What other tools read: method, channels, θ in radians, ∫p dω = 1, σ, measured mask, g, fits."""
    cap, _paper, inverse = captures["hg:0.8@0.05"]
    doc = inverse.model_dump(mode="json")
    assert doc["method"] == "inverse"
    assert [t["channel"] for t in doc["channels"]] == ["R", "G", "B"]
    for t in inverse.channels:
        th = t.theta_array()
        assert th[0] == 0.0 and abs(th[-1] - math.pi) < 1e-12
        mu = np.cos(th)
        total = 2 * math.pi * np.sum(0.5 * (t.values_array()[1:] + t.values_array()[:-1]) * (mu[:-1] - mu[1:]))
        assert abs(total - 1.0) < 1e-6, f"∫p dω = {total}"
        assert abs(t.g - cap.truth_model(t.channel.value).mean_cosine()) < 0.01, f"g = {t.g}"
        assert t.fits and t.fits[0].model in ("hg", "2hg")
        assert any(t.measured) and not all(t.measured)
    d = inverse.diagnostics[1]
    assert d.regularisation and d.regularisation_rule == "evidence"
    assert 0.5 < (d.chi2_reduced or 0) < 2.0, f"χ²/dof = {d.chi2_reduced}"
    # the beam centre is found to well under a pixel (truth in the sidecar)
    cx, cy = cap.truth["geometry"]["beam_center_px"]
    assert inverse.beam_center_px is not None
    assert math.hypot(inverse.beam_center_px[0] - cx, inverse.beam_center_px[1] - cy) < 0.3


def test_beam_normalisation_resolves_back_lobe(tmp_path: Path) -> None:
    """A two-lobe HG with a backward lobe: the sphere normalisation leans on the unmeasured back
    hemisphere; a bracket that records the unscattered spot gives the absolute scale instead.
    Both are reported; with the beam the measured range is within 2 % rms, and the beam and sphere
    scales of a plain HG agree within 3 %."""
    bracket = (1 / 25 / 8192, 1 / 25 / 256, 1 / 25 / 8, 1 / 25)
    cap = make_capture(tmp_path / "a", phase="2hg:0.8,0.9,-0.3", tau=0.25, exposures=bracket, seed=21)
    res = {
        mode: extract_frame_set(
            cap.frames, calibration=cap.calibration, coefficients=cap.coefficients,
            options=ExtractionOptions(ms_correction="off", normalisation=mode),
        )
        for mode in ("sphere", "beam")
    }
    for ch in ("R", "G", "B"):
        e_beam = rms(errors(res["beam"], cap, ch)["rel"])
        assert e_beam < 0.02, f"{ch}: beam-normalised rms error {e_beam:.4f}"
        d = res["sphere"].diagnostics[["R", "G", "B"].index(ch)]
        assert d.normalisation_beam is not None and d.normalisation_disagreement is not None
        z = errors(res["sphere"], cap, ch)["z"]
        assert np.mean(np.abs(z) <= COVERAGE_K) >= COVERAGE_MIN, f"{ch}: sphere σ does not cover its scale"
    cap2 = make_capture(tmp_path / "b", phase="hg:0.9", tau=0.25, exposures=bracket, seed=22)
    r2 = extract_frame_set(cap2.frames, calibration=cap2.calibration, coefficients=cap2.coefficients,
                           options=ExtractionOptions(ms_correction="off", normalisation="sphere"))
    for d in r2.diagnostics:
        assert d.normalisation_disagreement is not None and abs(d.normalisation_disagreement) < 0.03, (
            f"{d.channel}: beam/sphere − 1 = {d.normalisation_disagreement}"
        )


def test_kernel_matches_forward_model() -> None:
    """The inverse's kernel against the forward model's E1 (annulus-averaged), within 2e-3."""
    from phasecat.pipelines import forward
    from phasecat.pipelines.extract.coverage import output_grid
    from phasecat.pipelines.phase import HenyeyGreenstein

    model = HenyeyGreenstein(0.9)
    th = output_grid(401)
    nodes = np.append(th[th < math.pi / 2], math.pi / 2)
    edges = np.array([0.2, 0.4, 1.0, 1.2, 5.0, 5.4, 20.0, 20.6, 45.0, 46.0])
    for rho in (0.0, 0.5):
        K = annulus_kernel(edges, nodes, depth_mm=50.0, sigma_t=0.01, sigma_s=0.009, beam_radius_mm=rho)
        mine = (K @ model.pdf(nodes))[::2]
        for (a, b), v in zip(zip(edges[::2], edges[1::2], strict=True), mine, strict=True):
            rr = np.linspace(a, b, 81)
            ref = forward.single_scattering_irradiance(
                rr, phase=model, depth_mm=50.0, sigma_t=0.01, sigma_s=0.009, beam_radius_mm=rho
            )
            avg = np.trapezoid(ref * rr, rr) / np.trapezoid(rr, rr)
            assert abs(v / avg - 1) < 2e-3, f"ρ={rho} bin [{a}, {b}] mm: kernel {v:.6g} vs forward {avg:.6g}"


@pytest.mark.parametrize("center", [(5.3, 8.1), (395.0, 150.2), (12.7, 290.1)])
def test_beam_next_to_frame_edge(center: tuple[float, float], tmp_path: Path) -> None:
    """A beam a few pixels from an edge or a corner: only partial annuli, the centre is found within a
    third of a pixel, and the centre error is carried into the profile's noise (the truth stays within
    3σ at ≥ 95 % of measured angles)."""
    cap = make_capture(tmp_path, phase="hg:0.9", tau=0.2, size=(400, 300), center=center, seed=61)
    res = extract_frame_set(cap.frames, calibration=cap.calibration, coefficients=cap.coefficients,
                            options=ExtractionOptions(ms_correction="off", channels=["G"]))
    assert res.beam_center_px is not None
    err = math.hypot(res.beam_center_px[0] - center[0], res.beam_center_px[1] - center[1])
    assert err < 0.34, f"centre off by {err:.3f} px"
    e = errors(res, cap, "G")
    inside = float(np.mean(np.abs(e["z"]) <= COVERAGE_K))
    assert inside >= COVERAGE_MIN, f"within 3σ at {100 * inside:.1f} %"
    assert rms(e["rel"]) < 0.03, f"rms error {rms(e['rel']):.4f}"
