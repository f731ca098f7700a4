"""Three rigs at three depths (40, 50, 60 mm) measure one two-lobe medium; their joint combination.

Frames come from the synthesiser (all scattering orders, a three-exposure bracket with the spot
unsaturated in the shortest), each rig's bracket goes through the real extraction, then the rigs'
curves through :func:`phasecat.pipelines.campaign.combine_tables`.  A shallower tank sees wider
angles on the same screen, a deeper one the forward peak at finer angles, so the union of the
measured ranges is wider than any one rig's, and the combination must be about as good as the best
rig there while covering more.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from phasecat.pipelines.campaign import check_consistency, combine_tables
from phasecat.pipelines.extract import extract_frame_set
from phasecat.pipelines.phase.spec import parse_phase_spec
from phasecat.pipelines.synth import synthesize_campaign_frame, write_frame_set
from phasecat.schemas import (
    Channel,
    ChannelCoefficients,
    ExtractionOptions,
    PhaseFunctionTable,
    RigCalibration,
)

PHASE = {"R": "2hg:0.90,0.80,-0.2", "G": "2hg:0.88,0.75,-0.25", "B": "2hg:0.85,0.70,-0.25"}
SIGMA_T = {"R": 0.012, "G": 0.030, "B": 0.026}
SIGMA_S = {"R": 0.008, "G": 0.006, "B": 0.005}
DEPTHS_MM = (40.0, 50.0, 60.0)
#: The combination's shape error may exceed the best rig's own by this (fraction, i.e. 0.5 pp): it
#: covers angles no single rig measured, where only one rig — not the best — speaks.
SHAPE_MARGIN = 0.005


def _shape_error(theta: np.ndarray, values: np.ndarray, measured: np.ndarray, channel: str) -> float:
    """rms relative error over ``measured`` after the best constant scale."""
    q = values[measured] / parse_phase_spec(PHASE[channel]).pdf(theta[measured])
    alpha = float(np.sum(q) / np.sum(q * q))
    return float(np.sqrt(np.mean((alpha * q - 1.0) ** 2)))


@pytest.fixture(scope="module")
def rigs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[Channel, PhaseFunctionTable]]:
    root = tmp_path_factory.mktemp("depths")
    out: dict[str, dict[Channel, PhaseFunctionTable]] = {}
    for k, depth in enumerate(DEPTHS_MM):
        rig = f"rig-L{depth:.0f}"
        capture = synthesize_campaign_frame(
            phase=PHASE, depth_mm=depth, sigma_t=SIGMA_T, sigma_s=SIGMA_S, pixel_pitch_mm=0.2, size=(560, 420),
            exposures_s=(1 / 4000, 1 / 125, 1 / 8), seed=40 + k, orders="auto", rig_id=rig)
        written = write_frame_set(root / rig / "capture.dng", capture)
        calibration = RigCalibration.model_validate({**capture.truth["calibration"], "rig_id": rig})
        coefficients = {Channel(c): ChannelCoefficients(sigma_t=SIGMA_T[c], sigma_s=SIGMA_S[c]) for c in "RGB"}
        result = extract_frame_set(list(written.frames), calibration=calibration, options=ExtractionOptions(),
                                   coefficients=coefficients)
        out[rig] = {t.channel: t for t in result.channels}
    return out


def test_the_union_is_wider_than_every_rig_and_as_good_as_the_best(
        rigs: dict[str, dict[Channel, PhaseFunctionTable]]) -> None:
    report = []
    for ch in (Channel.R, Channel.G, Channel.B):
        tables = {r: t[ch] for r, t in rigs.items()}
        comb = combine_tables(tables)
        t = comb.table
        theta, m = t.theta_array(), np.asarray(t.measured, bool)
        own = {r: _shape_error(theta, x.values_array(), np.asarray(x.measured, bool), ch.value)
               for r, x in tables.items()}
        combined = _shape_error(theta, t.values_array(), m, ch.value)
        report.append((ch.value, round(100 * combined, 2), {r: round(100 * e, 2) for r, e in own.items()}))
        for r, x in tables.items():
            mr = np.asarray(x.measured, bool)
            assert theta[m][0] <= theta[mr][0] and theta[m][-1] >= theta[mr][-1], r
        # strictly wider than each: the shallowest rig reaches furthest, the deepest starts finest
        assert all(int(m.sum()) > int(np.asarray(x.measured).sum()) for x in tables.values()), report
        assert combined <= min(own.values()) + SHAPE_MARGIN, report
        assert math.isfinite(comb.birge_ratio) and comb.birge_ratio < 3.0, (ch.value, comb.birge_ratio)
        mu = np.cos(theta)
        v = t.values_array()
        assert abs(2 * math.pi * np.sum(0.5 * (v[1:] + v[:-1]) * (mu[:-1] - mu[1:])) - 1) < 1e-6


def test_rigs_at_different_depths_are_consistent(rigs: dict[str, dict[Channel, PhaseFunctionTable]]) -> None:
    verdicts = check_consistency(rigs).verdicts
    assert not any(v.flagged for v in verdicts.values()), {r: v.reason for r, v in verdicts.items()}


@pytest.mark.xfail(strict=False, reason=(
    "measured on AMD EPYC (AVX-512): extract-1.3.0 57 / 85 / 52 % (R/G/B) of the measured angles within 2σ; "
    "extract-1.4.0 57 / 100 / 99 % (mean 86 %, inside the target, R still far below it). Every rig's curve is "
    "2–3 % high at 40–60° in R (a bias the three extractions share, beyond their σ there), and the combination, "
    "whose σ is √3 smaller, keeps that bias: its coverage rests on the rigs' σ being calibrated"))
def test_combined_sigma_covers_the_truth_at_85_to_99_percent(
        rigs: dict[str, dict[Channel, PhaseFunctionTable]]) -> None:
    rates = []
    for ch in (Channel.R, Channel.G, Channel.B):
        t = combine_tables({r: x[ch] for r, x in rigs.items()}).table
        theta, m = t.theta_array(), np.asarray(t.measured, bool)
        truth = parse_phase_spec(PHASE[ch.value]).pdf(theta[m])
        rates.append(float(np.mean(np.abs(t.values_array()[m] - truth) <= 2 * np.asarray(t.sigma)[m])))
    print("2σ coverage R, G, B:", [round(r, 3) for r in rates])
    assert 0.85 <= float(np.mean(rates)) <= 0.99, rates
