"""The campaign report's figures follow the conventions of every Phasecat plot (structure, not pixels): the
curves over the measured range with labelled decades, the fill dashed, the legend outside, a polar panel;
the ratios on a log angle axis over the common range; each channel's plots in a block of its own."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg

from phasecat.pipelines.campaign_report import curves_figure, medium_report, ratio_figure, write_report
from phasecat.schemas import Channel
from phasecat.schemas.campaign import CampaignReport, MediumReport
from phasecat.testing.catalogue import hg_table


def medium() -> MediumReport:
    """Three rigs of one medium (HG g = 0.8, measured 2–50°, independent noise)."""
    curves = {f"rig-{k}": {Channel.G: hg_table(0.8, "G", n=361, seed=i)} for i, k in enumerate("abc")}
    section, _ = medium_report("milk", curves, name="Milk")
    return section


def _outside(fig, ax) -> bool:  # type: ignore[no-untyped-def]
    FigureCanvasAgg(fig).draw()
    a, b = ax.get_legend().get_window_extent(), ax.get_window_extent()
    return not (a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1)


def test_curves_figure() -> None:
    from phasecat.pipelines.phase import HenyeyGreenstein

    fig = curves_figure(medium(), Channel.G, HenyeyGreenstein(0.8))
    ax, pax = fig.axes
    assert pax.name == "polar" and _outside(fig, ax)
    lo, hi = ax.get_xlim()
    assert lo <= 2.0 and 50.0 < hi < 100.0, (lo, hi)
    y0, y1 = ax.get_ylim()
    decades = [t for t in ax.get_yticks() if y0 <= t <= y1]
    assert len(decades) >= 3 and all(abs(math.log10(t) - round(math.log10(t))) < 1e-9 for t in decades)
    assert all(lab.get_text() for t, lab in zip(ax.get_yticks(), ax.get_yticklabels(), strict=True) if y0 <= t <= y1)
    fills = [ln for ln in ax.get_lines() if ln.get_gid() == "fill"]
    assert len(fills) == 4 and all(ln.get_linestyle() == "--" for ln in fills)  # three rigs and the combination
    truth = [ln for ln in ax.get_lines() if ln.get_label().startswith("truth")]
    assert truth and truth[0].get_linestyle() == ":"


def test_ratio_figure() -> None:
    m = medium()
    fig = ratio_figure(m, Channel.G)
    (ax,) = fig.axes
    assert ax.get_xscale() == "log" and _outside(fig, ax)
    assert m.combined is not None
    comb = m.combined.channels[0]
    common = np.degrees(np.asarray(comb.theta)[np.asarray(comb.measured, bool)])
    assert ax.get_xlim() == pytest.approx((common[0], common[-1]))
    FigureCanvasAgg(fig).draw()
    lo, hi = ax.get_xlim()
    labelled = [lab.get_text() for t, lab in zip(ax.get_xticks(), ax.get_xticklabels(), strict=True) if lo <= t <= hi]
    assert len(labelled) >= 3 and all(t.endswith("°") for t in labelled), labelled  # 2–50°: 2°, 5°, 10°, 20°


def test_each_channel_has_its_plot_block(tmp_path: Path) -> None:
    index, _ = write_report(CampaignReport(campaign="c", channels=[Channel.G], chi2_threshold=2.0, media=[medium()]), tmp_path)
    html = index.read_text(encoding="utf-8")
    block = re.search(r"<figure class='channel-plots' id='plots-milk-G'>(.*?)</figure>", html, re.S)
    assert block is not None and block.group(1).count("<img ") == 2
