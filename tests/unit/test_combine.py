"""The joint combination of several rigs' curves (pipelines/combine.py) on constructed tables.

Every table here is built from a known Henyey–Greenstein truth on the extraction's kind of grid: the
rigs' measured ranges differ, each rig's level is off by a known factor (what its own fill does to its
normalisation), and noise, when added, is Gaussian with the table's own σ — so what the fit must
return is known exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from phasecat.pipelines.combine import joint_combination
from phasecat.pipelines.phase import HenyeyGreenstein
from phasecat.schemas import Channel, PhaseFunctionTable

THETA = np.concatenate([np.linspace(0.0, math.radians(5), 40), np.linspace(math.radians(5.5), math.pi, 260)])
_HG = HenyeyGreenstein(0.8)


class _Truth:
    """HG(0.8) normalised by the same trapezoid rule on THETA as the tables (so ∫ is exactly 1 there)."""

    norm = 1.0

    def pdf(self, theta: np.ndarray) -> np.ndarray:
        return _HG.pdf(theta) / self.norm


TRUTH = _Truth()


def _integral(theta: np.ndarray, p: np.ndarray) -> float:
    mu = np.cos(theta)
    return float(2 * math.pi * np.sum(0.5 * (p[1:] + p[:-1]) * (mu[:-1] - mu[1:])))


TRUTH.norm = _integral(THETA, _HG.pdf(THETA))


def _rig(lo_deg: float, hi_deg: float, *, level: float = 1.0, rel_sigma: float = 0.01, level_sigma: float = 0.02,
         fill_g: float = 0.6, noise: np.random.Generator | None = None) -> PhaseFunctionTable:
    """A rig measuring [lo, hi]: the truth × ``level`` there (with Gaussian noise of σ = rel_sigma·p when
    ``noise`` is given), an HG(fill_g) fill outside joined to it and scaled to make ∫p dω = 1 — how a
    rig's own fill sets its level — and σ = the statistical part and its level σ in quadrature."""
    truth = TRUTH.pdf(THETA)
    measured = (THETA >= math.radians(lo_deg)) & (THETA <= math.radians(hi_deg))
    fill = HenyeyGreenstein(fill_g).pdf(THETA)
    idx = np.flatnonzero(measured)
    values = np.where(measured, level * truth, 0.0)
    stat = rel_sigma * values
    if noise is not None:
        values = np.where(measured, values + noise.normal(0.0, 1.0, values.size) * stat, values)
    below, above = THETA < THETA[idx[0]], THETA > THETA[idx[-1]]
    values[below] = fill[below] * values[idx[0]] / fill[idx[0]]
    values[above] = fill[above] * values[idx[-1]] / fill[idx[-1]]
    outside = ~measured
    m_meas = _integral(THETA, np.where(measured, values, 0.0))
    m_fill = _integral(THETA, np.where(outside, values, 0.0))
    # the integral is linear: this factor on the fill makes it exactly 1
    values = np.where(outside, values * (1.0 - m_meas) / m_fill, values)
    sigma = np.hypot(stat, values * level_sigma)
    return PhaseFunctionTable(channel=Channel.G, theta=THETA.tolist(), values=np.maximum(values, 0).tolist(),
                              sigma=np.maximum(sigma, 1e-12).tolist(), measured=measured.tolist(),
                              g=0.8, level_rel_sigma=level_sigma)


def test_union_of_ranges_and_exact_shape_from_noise_free_rigs() -> None:
    a, b = _rig(1.0, 40.0, level=1.03), _rig(10.0, 70.0, level=0.96)
    comb = joint_combination({"a": a, "b": b})
    t = comb.table
    m = np.asarray(t.measured)
    th = np.degrees(THETA[m])
    assert th[0] == pytest.approx(np.degrees(THETA[np.asarray(a.measured)][0]))
    assert th[-1] == pytest.approx(np.degrees(THETA[np.asarray(b.measured)][-1]))
    assert comb.n_common == int((np.asarray(a.measured) & np.asarray(b.measured)).sum())
    # the shape over the union is the truth's, whatever the levels: the scales take up the levels
    # (a/b = 1.03/0.96 to the precision ~150 shared angles of 1 % give the ratio; the levels' own σ
    # pull on it as much as that precision allows)
    ratio = t.values_array()[m] / TRUTH.pdf(THETA[m])
    assert np.ptp(ratio) / np.mean(ratio) < 1e-3
    assert comb.rig_scales["a"] / comb.rig_scales["b"] == pytest.approx(1.03 / 0.96, rel=1e-3)
    # equal level σ: the combined level lies between the two
    assert 0.96 < float(np.mean(ratio)) < 1.03
    assert _integral(THETA, t.values_array()) == pytest.approx(1.0, abs=1e-9)
    assert comb.birge_ratio < 0.1  # noise-free rigs that agree


def test_the_level_follows_the_rig_whose_level_is_known_better() -> None:
    a = _rig(1.0, 25.0, level=1.05, level_sigma=0.005)
    b = _rig(10.0, 40.0, level=0.95, level_sigma=0.05)
    comb = joint_combination({"a": a, "b": b})
    m = np.asarray(comb.table.measured)
    level = float(np.mean(comb.table.values_array()[m] / TRUTH.pdf(THETA[m])))
    assert abs(level - 1.05) < 0.002, level
    assert comb.table.level_rel_sigma == pytest.approx(1 / math.sqrt(1 / 0.005**2 + 1 / 0.05**2), rel=1e-9)


def test_fill_beyond_the_union_comes_from_the_widest_rig_and_joins_it() -> None:
    # b's fill is the truth's shape (so b joins it without a step); a's is far off and must not enter
    a, b = _rig(0.0, 40.0, fill_g=0.2), _rig(10.0, 70.0, fill_g=0.8)
    comb = joint_combination({"a": a, "b": b})
    t = comb.table
    v = t.values_array()
    above = THETA > math.radians(70.0) + 1e-9
    above &= ~np.asarray(t.measured)
    shape = v[above] / b.values_array()[above]
    assert np.ptp(shape) / np.mean(shape) < 1e-9  # b's fill, scaled
    last = np.flatnonzero(np.asarray(t.measured))[-1]
    own = b.values_array()
    step = (v[last + 1] / v[last]) / (own[last + 1] / own[last])
    assert step == pytest.approx(1.0, abs=1e-3)  # the curve goes on as b's own does: no new step at the edge
    assert comb.table.provenance is not None
    assert comb.table.provenance.parameters["fill_scale"] == pytest.approx(1.0, abs=1e-3)


def test_sigma_covers_the_truth_at_the_stated_rate() -> None:
    """Independent Gaussian noise of the tables' own σ: the truth within 2σ of the combination at ~95 %
    of the measured angles (pooled over 40 realisations), neither far fewer nor all."""
    rng = np.random.default_rng(7)
    inside, total = 0, 0
    for _ in range(40):
        tabs = {k: _rig(lo, hi, level=lv, noise=rng) for k, (lo, hi, lv) in
                {"a": (1.0, 40.0, 1.0), "b": (5.0, 55.0, 1.0), "c": (10.0, 70.0, 1.0)}.items()}
        t = joint_combination(tabs).table
        m = np.asarray(t.measured)
        # the shape: divide out the best level (the truth's level is the rigs' common one)
        v, s = t.values_array()[m], np.asarray(t.sigma)[m]
        truth = TRUTH.pdf(THETA[m])
        level = float(np.exp(np.mean(np.log(v / truth))))
        stat = np.sqrt(np.maximum(s**2 - (v * (t.level_rel_sigma or 0.0)) ** 2, 0.0))
        inside += int(np.sum(np.abs(v - level * truth) <= 2 * stat))
        total += int(m.sum())
    rate = inside / total
    assert 0.90 <= rate <= 0.99, rate


def test_rigs_that_disagree_widen_sigma_by_the_birge_ratio() -> None:
    a = _rig(1.0, 60.0)
    tilted = _rig(1.0, 60.0)
    tilt = 1.0 + 0.2 * THETA / math.radians(60)  # 20 % at 60°, far beyond the 1 % σ
    b = tilted.model_copy(update={"values": (tilted.values_array() * tilt).tolist()})
    consistent = joint_combination({"a": a, "b": a})
    comb = joint_combination({"a": a, "b": b})
    assert comb.birge_ratio > 1.5
    m = np.asarray(comb.table.measured)
    ratio = np.asarray(comb.table.sigma)[m] / np.asarray(consistent.table.sigma)[m]
    assert float(np.median(ratio)) > 1.3


def test_one_table_is_returned_as_it_was() -> None:
    a = _rig(2.0, 50.0)
    t = joint_combination({"a": a}).table
    np.testing.assert_allclose(t.values_array(), a.values_array(), rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(np.asarray(t.sigma), np.asarray(a.sigma), rtol=1e-9)
    assert t.measured == a.measured


def test_a_table_without_a_level_sigma_still_combines() -> None:
    a = _rig(1.0, 40.0).model_copy(update={"level_rel_sigma": None})
    b = _rig(10.0, 70.0).model_copy(update={"level_rel_sigma": None})
    t = joint_combination({"a": a, "b": b}).table
    assert np.all(np.isfinite(t.values_array())) and np.all(np.asarray(t.sigma) > 0)
    assert _integral(THETA, t.values_array()) == pytest.approx(1.0, abs=1e-6)
