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
    assert any(t.startswith("dotted: extrapolated") for t in texts)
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
