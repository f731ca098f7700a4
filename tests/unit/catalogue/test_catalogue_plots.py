"""The catalogue's ``plot.png`` follows the figure conventions of every Phasecat plot (structure, not pixels):
the angle axis over the measured range, labelled decades, the legend outside, the fill dashed, a polar panel."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from phasecat.schemas import Channel
from phasecat.schemas.catalogue import PhaseFunctionVersionPublic
from phasecat.services.catalogue import plots
from phasecat.services.catalogue.repository import Catalogue
from phasecat.testing.catalogue import hg_table


@pytest.fixture
def versions(sqlite_url: str) -> list[PhaseFunctionVersionPublic]:
    cat = Catalogue.from_url(sqlite_url)
    cat.publish("milk", [hg_table(0.8, "R"), hg_table(0.75, "G")])
    return [cat.get_version("milk", Channel(ch), "latest") for ch in ("R", "G")]


def test_catalogue_plot_structure(versions: list[PhaseFunctionVersionPublic]) -> None:
    fig = Figure(figsize=(11, 5.2), layout="constrained")
    plots._draw(fig, versions, "milk · latest")
    FigureCanvasAgg(fig).draw()
    ax, pax = fig.axes
    assert pax.name == "polar"
    measured = np.asarray(versions[0].table.measured, bool)
    deg = np.degrees(np.asarray(versions[0].table.theta))[measured]
    lo, hi = ax.get_xlim()
    assert lo <= deg.min() and deg.max() < hi < 120, (lo, hi)  # hg_table: measured 2–50°
    y0, y1 = ax.get_ylim()
    labelled = [lab.get_text() for t, lab in zip(ax.get_yticks(), ax.get_yticklabels(), strict=True) if y0 <= t <= y1]
    assert len(labelled) >= 3 and all("10^{" in t for t in labelled), labelled
    legend = ax.get_legend().get_window_extent()
    for panel in (ax, pax):
        box = panel.get_window_extent()
        assert not (legend.x0 < box.x1 and box.x0 < legend.x1 and legend.y0 < box.y1 and box.y0 < legend.y1)
    styles = {ln.get_gid(): ln.get_linestyle() for ln in ax.get_lines() if ln.get_gid()}
    assert styles == {"fill": "--", "measured": "-"}
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(t.startswith("R v1: g = 0.800") for t in texts), texts


def test_plot_png_is_a_png(versions: list[PhaseFunctionVersionPublic]) -> None:
    data = plots.plot_png(versions, title="milk")
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
