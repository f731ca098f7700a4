from __future__ import annotations

import math

import numpy as np
import pytest

from phasecat.pipelines.plotting import Curve, plot_phase_functions


def test_plot_writes_a_png(tmp_path) -> None:
    theta = np.linspace(0, math.pi, 181)
    p = np.exp(-3 * theta) / 2
    measured = theta < 1.0
    path = plot_phase_functions(
        [Curve("R", theta, p, sigma=0.05 * p, measured=measured, channel="R"), Curve("truth", theta, p * 1.1)],
        tmp_path / "x.png",
        title="test",
    )
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_plot_refuses_nothing_to_draw(tmp_path) -> None:
    with pytest.raises(ValueError, match="curves is empty"):
        plot_phase_functions([], tmp_path / "x.png")


def _figure_of(curves, **kw):  # type: ignore[no-untyped-def]
    from matplotlib.figure import Figure

    from phasecat.pipelines.plotting import draw_phase_functions

    fig = Figure(figsize=(12, 4.8))
    ax, pax = draw_phase_functions(fig, curves, **kw)
    return fig, ax, pax


def _channel_curves(theta, p, measured):  # type: ignore[no-untyped-def]
    # three identical channels, as a grey medium gives
    return [Curve(ch, theta, p, sigma=0.05 * p, measured=measured, channel=ch, g=0.81, g_std=0.02, g_measured=0.7)
            for ch in "RGB"]


def test_plot_elements_explain_themselves() -> None:
    """Legend states the band convention, the measured range (shaded, with its limits) and the
    extrapolation; g ± its uncertainty and its measured part; labelled polar rings."""
    from phasecat.pipelines.plotting import BAND_LABEL, ring_label

    theta = np.linspace(0, math.pi, 181)
    p = np.exp(-3 * theta) / 2
    measured = (theta >= math.radians(1.0) - 1e-9) & (theta <= math.radians(45.0) + 1e-9)
    _fig, ax, pax = _figure_of(_channel_curves(theta, p, measured))
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert BAND_LABEL in texts and "±1σ" in BAND_LABEL
    span_text = [t for t in texts if t.startswith("shaded: measured θ range")]
    assert span_text and "1.0–45.0°" in span_text[0], texts
    assert any(t.startswith("dashed, lighter: extrapolated") for t in texts)
    assert any("g = 0.810 ± 0.020 (0.700 from measured θ)" in t for t in texts), texts
    # the shaded span covers exactly the measured range
    xs = [np.asarray(ax.transData.inverted().transform(pt.get_window_extent()))[:, 0] for pt in ax.patches]
    assert any(abs(x.min() - 1.0) < 0.6 and abs(x.max() - 45.0) < 0.6 for x in xs), xs
    # the polar rings are labelled with values of p
    ring_texts = [t.get_text() for t in pax.get_yticklabels()]
    assert ring_texts and all(t.startswith("10$^{") for t in ring_texts), ring_texts
    top = math.ceil(math.log10(p.max()))
    assert ring_label(top) in ring_texts
    assert "log radius" in pax.get_title()


def test_identical_channels_stay_distinguishable() -> None:
    """Equal curves differ in marker and line width, and the widest is drawn first (underneath)."""
    theta = np.linspace(0, math.pi, 181)
    p = np.exp(-3 * theta) / 2
    _fig, ax, _pax = _figure_of(_channel_curves(theta, p, theta < 1.0))
    lines = [ln for ln in ax.get_lines() if ln.get_label().startswith(("R:", "G:", "B:"))]
    assert [ln.get_label()[0] for ln in lines] == ["R", "G", "B"]
    assert len({ln.get_marker() for ln in lines}) == 3
    widths = [ln.get_linewidth() for ln in lines]
    assert widths == sorted(widths, reverse=True) and widths[0] > widths[-1]


def test_band_is_one_sigma_and_log_symmetric() -> None:
    from phasecat.pipelines.plotting import band_limits

    v = np.array([1.0, 1.0, 1.0])
    lo, hi = band_limits(v, np.array([0.1, 0.5, 3.0]))
    assert np.allclose(hi, [1.1, 1.5, 4.0])
    assert np.allclose(lo, [1 / 1.1, 1 / 1.5, 0.25])  # p / (1 + σ/p): p − σ to first order, never 0
    lo_small, _ = band_limits(np.array([1.0]), np.array([0.01]))
    assert abs(lo_small[0] - 0.99) < 1.1e-4


def test_render_png_bytes() -> None:
    from phasecat.pipelines.plotting import render_png

    theta = np.linspace(0, math.pi, 91)
    data = render_png([Curve("G", theta, np.full(theta.size, 1 / (4 * math.pi)), channel="G")])
    assert data[:8] == b"\x89PNG\r\n\x1a\n"


def test_fill_joins_the_data_smoothly() -> None:
    """Where measured samples end, the fill takes their value and the slope of ln p (no step, no kink):
    a 2HG truth measured over 1–45° with the HG fill."""
    from phasecat.pipelines.extract.coverage import fill_and_normalise, output_grid, two_hg_pdf

    theta = output_grid(181)
    truth = two_hg_pdf(theta, 0.85, 0.9, 0.3)
    measured = (theta >= math.radians(1.0)) & (theta <= math.radians(45.0))
    rng = np.random.default_rng(3)
    data = np.where(measured, truth * (1 + 0.002 * rng.standard_normal(theta.size)), 0.0)
    f = fill_and_normalise(theta, data, 0.002 * truth, measured)
    idx = np.nonzero(measured)[0]
    t = np.log(theta + 0.02)
    lp = np.log(f.values)
    for b, step in ((idx[-1], 1), (idx[0], -1)):
        inside = np.polyfit(t[b - 3 * step : b + step : step], lp[b - 3 * step : b + step : step], 1)[0]
        outside = (lp[b + step] - lp[b]) / (t[b + step] - t[b])
        assert abs(outside - inside) < 0.1 * abs(inside) + 0.05, f"slope {outside:.3f} vs {inside:.3f} at θ index {b}"
        # the first filled sample continues the data (no step): within 1 % of the measured curve's trend
        predicted = lp[b] + inside * (t[b + step] - t[b])
        assert abs(lp[b + step] - predicted) < 0.01


def test_extraction_plot_states_errors_and_g(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The extraction figure takes g_std / g_measured from the diagnostics and names error flags."""
    from phasecat.pipelines.extract.coverage import output_grid
    from phasecat.pipelines.extract.plot import extraction_curves, extraction_title, plot_extraction
    from phasecat.schemas import ChannelDiagnostics, ExtractionResult, PhaseFunctionTable, QualityFlag

    th = output_grid(91)
    p = np.full(th.size, 1 / (4 * math.pi))
    table = PhaseFunctionTable(channel="G", theta=th.tolist(), values=p.tolist(), sigma=(0.1 * p).tolist(),
                               measured=((th > 0.02) & (th < 0.9)).tolist(), g=0.0)
    diag = ChannelDiagnostics(channel="G", theta_min=0.02, theta_max=0.9, n_measured=40, g_std=0.05,
                              g_measured=0.1, mass_measured=0.2)
    res = ExtractionResult(method="inverse", channels=[table], diagnostics=[diag], algorithm_version="t",
                           quality_flags=[QualityFlag(code="ms_not_converged", channel="G", severity="error",
                                                      message="x")])
    (c,) = extraction_curves(res)
    assert c.legend_label() == "G: g = 0.000 ± 0.050 (0.100 from measured θ)"
    assert "ERROR: ms_not_converged [G]" in extraction_title(res)
    out = plot_extraction(res, tmp_path / "e.png")
    assert out.read_bytes()[:4] == b"\x89PNG"


# ------------------------------------------------------------------ the figure a paper prints (structure)


def _result(measured_deg=(1.0, 45.0), channels="RGB"):  # type: ignore[no-untyped-def]
    from phasecat.pipelines.extract.coverage import output_grid, two_hg_pdf
    from phasecat.schemas import ExtractionResult, PhaseFunctionTable

    th = output_grid(181)
    measured = (th >= math.radians(measured_deg[0])) & (th <= math.radians(measured_deg[1]))
    tables = []
    for k, ch in enumerate(channels):
        p = two_hg_pdf(th, 0.9, 0.8 + 0.05 * k, 0.3)
        tables.append(PhaseFunctionTable(channel=ch, theta=th.tolist(), values=p.tolist(), sigma=(0.05 * p).tolist(),
                                         measured=measured.tolist(), g=0.5))
    return ExtractionResult(method="inverse", channels=tables, algorithm_version="t")


def _drawn(fig):  # type: ignore[no-untyped-def]
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig).draw()
    return fig


def _overlap(a, b) -> bool:  # type: ignore[no-untyped-def]
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def test_angle_axis_spans_the_measured_range_and_some_fill() -> None:
    """1–45° measured: the axis shows that and a margin of the fill, not 0–180°; on a log axis the forward
    fill below 1° shows too."""
    res = _result((1.0, 45.0))
    ax = res.plot().axes[0]
    lo, hi = ax.get_xlim()
    assert lo <= 1.0 and 45.0 < hi <= 70.0, (lo, hi)
    assert ax.get_xscale() == "linear"
    log_ax = res.plot(log_theta=True).axes[0]
    lo, hi = log_ax.get_xlim()
    assert log_ax.get_xscale() == "log" and 0 < lo < 1.0 and 45.0 < hi <= 180.0, (lo, hi)
    ticks = [t for t in log_ax.get_xticks() if lo <= t <= hi]
    assert {1.0, 10.0} <= set(np.round(ticks, 9)), ticks


def test_p_axis_is_whole_decades_with_labelled_decades() -> None:
    fig = _drawn(_result().plot())
    ax = fig.axes[0]
    y0, y1 = ax.get_ylim()
    assert math.log10(y0) == round(math.log10(y0)) and math.log10(y1) == round(math.log10(y1)), (y0, y1)
    majors = [(t, lab.get_text()) for t, lab in zip(ax.get_yticks(), ax.get_yticklabels(), strict=True)
              if y0 <= t <= y1]
    assert len(majors) >= 3, majors
    for t, text in majors:
        assert abs(math.log10(t) - round(math.log10(t))) < 1e-9 and text, (t, text)
        assert "10^{" in text, text
    minors = [lab.get_text() for lab in ax.get_yticklabels(minor=True)]
    assert not any(minors), minors


@pytest.mark.parametrize("polar", [False, True])
def test_legend_sits_outside_the_data(polar: bool) -> None:
    fig = _drawn(_result().plot(polar=polar))
    ax = fig.axes[0]
    legend = ax.get_legend()
    assert legend is not None
    renderer = fig.canvas.get_renderer()
    box, axes_box = legend.get_window_extent(renderer), ax.get_window_extent(renderer)
    assert not _overlap(box, axes_box), (box, axes_box)
    assert fig.bbox.x0 <= box.x0 and box.x1 <= fig.bbox.x1 + 1, "legend cut off"


def test_two_panel_figure_keeps_its_legend_off_both_panels() -> None:
    from phasecat.pipelines.extract.plot import extraction_curves

    fig, ax, pax = _figure_of(extraction_curves(_result()))
    _drawn(fig)
    box = ax.get_legend().get_window_extent()
    assert not _overlap(box, ax.get_window_extent()) and not _overlap(box, pax.get_window_extent())


def test_fill_is_dashed_lighter_and_meets_the_data() -> None:
    """The extrapolated line differs in style and opacity and shares the edge samples of the measured
    line: no gap in the drawing where the data ends (both ends of the measured range)."""
    ax = _result((1.0, 45.0), channels="G").plot().axes[0]
    fill = [ln for ln in ax.get_lines() if ln.get_gid() == "fill"]
    data = [ln for ln in ax.get_lines() if ln.get_gid() == "measured"]
    assert len(fill) == len(data) == 1
    f, d = fill[0], data[0]
    assert f.get_linestyle() != d.get_linestyle() and f.get_linestyle() == "--"
    assert (f.get_alpha() or 1.0) < (d.get_alpha() or 1.0) and f.get_linewidth() < d.get_linewidth()
    fx, fy = np.asarray(f.get_xdata(), float), np.asarray(f.get_ydata(), float)
    dx, dy = np.asarray(d.get_xdata(), float), np.asarray(d.get_ydata(), float)
    shown = np.isfinite(dy)
    first, last = np.argmax(shown), len(shown) - 1 - np.argmax(shown[::-1])
    for edge in (first, last):
        assert np.isfinite(fy[edge]) and fy[edge] == dy[edge] and fx[edge] == dx[edge], edge
    assert np.isfinite(fy[first - 1]) and np.isfinite(fy[last + 1])  # the fill runs on from there
    assert not np.isfinite(fy[first + 1 : last]).any()  # and does not overdraw the data


def test_sigma_band_and_measured_range_are_drawn() -> None:
    from matplotlib.collections import PolyCollection

    ax = _result(channels="RG").plot().axes[0]
    bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert len(bands) >= 2 * 2  # measured and fill part of the band, per channel
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("±1σ" in t for t in texts) and any(t.startswith("shaded: measured θ range, 1.0–44.") for t in texts), texts


def test_polar_plot_and_given_axes() -> None:
    from matplotlib.figure import Figure

    res = _result()
    fig = res.plot(polar=True)
    assert fig.axes[0].name == "polar"
    assert [ln.get_gid() for ln in fig.axes[0].get_lines()].count("fill") == 3
    own = Figure()
    ax = own.add_subplot()
    assert res.plot(ax=ax, channels=["G"]) is own
    labels = [ln.get_label() for ln in ax.get_lines() if not ln.get_label().startswith("_")]
    assert labels and all(lab.startswith("G") for lab in labels), labels
    with pytest.raises(ValueError, match="polar axes"):
        res.plot(ax=ax, polar=True)
    with pytest.raises(ValueError, match=r"channels \['X'\] are not in the result"):
        res.plot(channels=["X"])


def test_plot_writes_a_png_at_path(tmp_path) -> None:  # type: ignore[no-untyped-def]
    out = _result().plot(tmp_path / "fig" / "p.png", log_theta=True)
    data = (tmp_path / "fig" / "p.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and out.axes[0].get_xscale() == "log"
