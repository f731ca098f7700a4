"""Pictures of phase functions: a log-p curve against angle and a polar plot (as in the paper's Fig. 5).

One module draws every phase-function figure in Phasecat (the extraction plot of the CLI and the demo,
``ExtractionResult.plot``, the catalogue's ``plot.png``, the campaign report), so the conventions are the
same everywhere, chosen for a figure that goes into a paper:

* θ in degrees on the axis, over the measured range and a margin of the model fill on either side (not
  0–180° when 1–45° was measured); ``log_theta`` spreads the forward peak over a log axis;
* p in sr⁻¹ with ∫p dω = 1 stated on the label, on a log axis whose limits are whole decades and whose
  decades are labelled (10⁻², 10⁻¹ …; the minor ticks unlabelled);
* the band is **±1σ** (68 %) of the stated per-angle uncertainty, and the legend says so; its lower
  edge is p / (1 + σ/p) — p − σ to first order, but never zero — so that a vague extrapolation does
  not drag a log axis down by decades;
* measured samples solid (with markers), the extrapolated (model-filled) samples dashed and lighter,
  drawn through the last measured sample so that the two parts meet without a gap; the measured θ range
  shaded (and named in the legend); references such as the truth dotted;
* the legend outside the data (to the right of a single plot, below a two-panel figure);
* each channel has its own colour *and* marker and line width, so identical channels drawn on top of
  each other stay distinguishable; a label can carry g with its uncertainty and the part of it that
  rests on measured angles;
* the polar plot shows log₁₀ p as radius with labelled rings (values in sr⁻¹), forward scattering to
  the right, the fill dashed there too.

:func:`draw_curves` and :func:`draw_polar` draw into one matplotlib axes; :func:`draw_phase_functions`
draws both panels into a ``Figure`` (for callers that manage their own figures, locks or caches);
:func:`plot_phase_functions` writes a PNG file and :func:`render_png` returns PNG bytes;
:func:`plot_result` is ``ExtractionResult.plot``.  :func:`curve_from_table` makes a :class:`Curve` from
a ``PhaseFunctionTable``, :func:`result_curves` the curves of an extraction result.  matplotlib is
imported inside the functions that draw.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phasecat.schemas.common import CHANNELS

#: Colours of the R, G, B channels (anything else cycles through matplotlib's palette).
CHANNEL_COLOURS = {"R": "#d62728", "G": "#2ca02c", "B": "#1f77b4"}
#: Markers and line widths per channel: drawn R (widest) first, B (narrowest) last, so that equal
#: curves show every colour.
CHANNEL_MARKERS = {"R": "o", "G": "s", "B": "^"}
CHANNEL_WIDTHS = {"R": 2.6, "G": 1.8, "B": 1.0}
#: The band's width in units of the stated σ (one convention for every plot).
BAND_SIGMA = 1.0
BAND_LABEL = "band: ±1σ (68 %) of the stated uncertainty"
MEASURED_LABEL = "shaded: measured θ range"
EXTRAPOLATED_LABEL = "dashed, lighter: extrapolated (model fill)"
#: The extrapolated part's line style and its opacity against the measured part.
FILL_STYLE = "--"
FILL_ALPHA = 0.55
#: How much of the fill the angle axis shows beyond the measured range: a quarter of the range's
#: width on a linear axis (at least 2°), a factor 3 below and 1.5 above it on a log axis.
FILL_MARGIN = 0.25
#: At most this many decades on the p axis (a fill that falls further is cut at the bottom).
MAX_DECADES = 9


@dataclass(frozen=True)
class Curve:
    """One curve to draw: θ in radians, p in sr⁻¹ (∫p dω = 1), σ the 1σ per angle (same unit).

    ``g``, ``g_std``, ``g_measured``: when given, the label states g ± g_std and the part of g over
    the measured angles.  ``style``: a matplotlib line style for the measured (or whole) curve.
    ``reference``: a curve to compare with (the truth): drawn dotted and thin, without a band, and not
    counted in the measured range."""

    label: str
    theta: np.ndarray
    values: np.ndarray
    sigma: np.ndarray | None = None
    measured: np.ndarray | None = None
    channel: str | None = None
    style: str = "-"
    g: float | None = None
    g_std: float | None = None
    g_measured: float | None = None
    reference: bool = False
    extra: dict[str, object] = field(default_factory=dict)

    def legend_label(self) -> str:
        if self.g is None:
            return self.label
        text = f"{self.label}: g = {self.g:.3f}"
        if self.g_std is not None:
            text += f" ± {self.g_std:.3f}"
        if self.g_measured is not None:
            text += f" ({self.g_measured:.3f} from measured θ)"
        return text


def curve_from_table(table: Any, *, label: str | None = None, style: str = "-", g_std: float | None = None,
                     g_measured: float | None = None, channel_colours: bool = True) -> Curve:
    """A :class:`Curve` from a ``PhaseFunctionTable`` (its θ, values, σ, measured mask, channel, g);
    ``channel_colours=False``: matplotlib's colour cycle instead of the channel's colour (to compare
    tables of one channel, e.g. two versions)."""
    ch = getattr(table.channel, "value", table.channel)
    return Curve(
        label=label or str(ch),
        theta=np.asarray(table.theta, float),
        values=np.asarray(table.values, float),
        sigma=None if table.sigma is None else np.asarray(table.sigma, float),
        measured=None if table.measured is None else np.asarray(table.measured, bool),
        channel=str(ch) if channel_colours else None,
        style=style,
        g=getattr(table, "g", None),
        g_std=g_std,
        g_measured=g_measured,
    )


def result_curves(result: Any, *, channels: Sequence[str] | None = None,
                  truth: Mapping[Any, Any] | None = None) -> list[Curve]:
    """One curve per channel of an ``ExtractionResult`` (g ± g_std and its measured part from the
    diagnostics), only ``channels`` when given, and the truth dotted when ``truth`` maps channels to
    phase models (anything with ``pdf(theta)``) or tables (``{"theta": …, "values": …}``)."""
    wanted = None if channels is None else [str(getattr(c, "value", c)).upper() for c in channels]
    have = [t.channel.value for t in result.channels]
    if wanted is not None and (missing := [c for c in wanted if c not in have]):
        raise ValueError(f"channels {missing} are not in the result (it has {have})")
    diags = {d.channel.value: d for d in result.diagnostics}
    curves: list[Curve] = []
    for t in result.channels:
        ch = t.channel.value
        if wanted is not None and ch not in wanted:
            continue
        d = diags.get(ch)
        curves.append(curve_from_table(t, label=ch, g_std=d.g_std if d else None,
                                       g_measured=d.g_measured if d else None))
        model = truth.get(ch, truth.get(t.channel)) if truth else None
        if model is None:
            continue
        th = np.asarray(t.theta, float)
        if hasattr(model, "pdf"):
            vals = np.asarray(model.pdf(th), float)
            g_true = float(model.mean_cosine()) if hasattr(model, "mean_cosine") else None
        elif isinstance(model, Mapping) and "theta" in model:
            vals = np.interp(th, np.asarray(model["theta"]), np.asarray(model["values"]))
            g_true = None
        else:
            continue
        curves.append(Curve(label=f"{ch} truth", theta=th, values=vals, channel=ch, style=":", g=g_true,
                            reference=True))
    return curves


def result_title(result: Any) -> str:
    """The figure's title: the method and, on a second line, every error-severity flag with its channels
    (a curve that must not be trusted says so on its own picture)."""
    title = f"extracted phase functions ({result.method.value})"
    errors: dict[str, list[str]] = {}
    for f in result.quality_flags:
        if f.severity == "error":
            errors.setdefault(f.code, []).append(f.channel.value if f.channel else "all")
    if errors:
        title += "\nERROR: " + "; ".join(f"{code} [{','.join(chs)}]" for code, chs in errors.items())
    return title


def _colour(curve: Curve, index: int) -> str:
    if curve.channel in CHANNEL_COLOURS:
        return CHANNEL_COLOURS[curve.channel]
    return f"C{index % 10}"


def band_limits(values: np.ndarray, sigma: np.ndarray, k: float = BAND_SIGMA) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper edge of the ±kσ band: p / (1 + kσ/p) (≈ p − kσ while kσ ≪ p) and p + kσ."""
    v = np.asarray(values, float)
    s = k * np.asarray(sigma, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        lo = np.where(v > 0, v / (1.0 + s / np.where(v > 0, v, 1.0)), 0.0)
    return lo, v + s


def _measured_spans(curves: Sequence[Curve]) -> list[tuple[float, float]]:
    """Distinct measured θ ranges (degrees), merged when within half a degree of each other."""
    spans: list[tuple[float, float]] = []
    for c in curves:
        if c.measured is None or c.reference:
            continue
        m = np.asarray(c.measured, bool)
        if not m.any() or m.all():
            continue
        deg = np.degrees(np.asarray(c.theta, float))
        span = (float(deg[m].min()), float(deg[m].max()))
        if not any(abs(a - span[0]) < 0.5 and abs(b - span[1]) < 0.5 for a, b in spans):
            spans.append(span)
    return spans


def _order(curves: Sequence[Curve]) -> list[int]:
    """Draw order: wider channel lines first, references last."""
    rank = {c: i for i, c in enumerate(CHANNELS)}
    return sorted(range(len(curves)), key=lambda i: (curves[i].reference, rank.get(curves[i].channel or "", 3), i))


def fill_mask(measured: np.ndarray) -> np.ndarray:
    """Samples the extrapolated line goes through: the unmeasured ones and the measured samples next to
    them, so that the dashed fill starts where the solid data ends (no gap, no step)."""
    m = np.asarray(measured, bool)
    edge = np.zeros_like(m)
    edge[:-1] |= m[:-1] & ~m[1:]
    edge[1:] |= m[1:] & ~m[:-1]
    return ~m | edge


def theta_limits(curves: Sequence[Curve], *, log_theta: bool = False,
                 theta_range_deg: tuple[float, float] | None = None) -> tuple[float, float]:
    """The angle axis's limits (degrees): the measured range (every curve's, if none states one) and a
    margin of the fill on either side (:data:`FILL_MARGIN`), within (0, 180]."""
    data = [c for c in curves if not c.reference] or list(curves)
    smallest = min((float(np.degrees(t[t > 0]).min()) for t in (np.asarray(c.theta, float) for c in data)
                    if np.any(t > 0)), default=0.1)
    if theta_range_deg is not None:
        lo, hi = (float(v) for v in theta_range_deg)
        if not (0 <= lo < hi <= 180):
            raise ValueError(f"theta_range_deg = {theta_range_deg!r} must be 0 ≤ a < b ≤ 180")
        return (max(lo, smallest), hi) if log_theta else (lo, hi)
    spans = _measured_spans(data)
    if spans:
        lo, hi = min(a for a, _ in spans), max(b for _, b in spans)
    else:
        degs = [np.degrees(np.asarray(c.theta, float)) for c in data]
        lo, hi = min(float(d.min()) for d in degs), max(float(d.max()) for d in degs)
    if log_theta:
        return max(smallest, lo / 3.0 if lo > 0 else smallest), min(180.0, max(hi * 1.5, smallest * 10))
    pad = max(2.0, FILL_MARGIN * (hi - lo))
    return max(0.0, lo - pad), min(180.0, hi + pad)


def decade_limits(low: float, high: float) -> tuple[float, float]:
    """Whole decades around [low, high] (at least one, at most :data:`MAX_DECADES`)."""
    bottom, top = math.floor(math.log10(low)), math.ceil(math.log10(high))
    if top == bottom:  # low = high = a power of ten
        bottom, top = bottom - 1, top + 1
    return 10.0 ** max(bottom, top - MAX_DECADES), 10.0**top


def _draw_one(ax: Any, c: Curve, colour: str, inside: np.ndarray) -> bool:
    """One curve (measured solid, fill dashed and lighter, band); True when it has a fill."""
    deg = np.degrees(np.asarray(c.theta, dtype=np.float64))
    values = np.asarray(c.values, dtype=np.float64)
    shown = np.where(values > 0, values, np.nan)
    lw = 1.2 if c.reference else CHANNEL_WIDTHS.get(c.channel or "", 1.4)
    if c.reference:
        ax.plot(deg, shown, c.style if c.style != "-" else ":", color=colour, lw=lw, label=c.legend_label())
        return False
    marker = CHANNEL_MARKERS.get(c.channel or "")
    every = max(1, int(np.sum(inside)) // 14)
    meas = np.ones(deg.size, bool) if c.measured is None else np.asarray(c.measured, dtype=bool)
    filled = fill_mask(meas) if not meas.all() else np.zeros(deg.size, bool)
    if filled.any():
        ax.plot(deg, np.where(filled, shown, np.nan), FILL_STYLE, color=colour, alpha=FILL_ALPHA,
                lw=max(0.9, 0.7 * lw), label="_nolegend_", gid="fill")
    ax.plot(deg, np.where(meas, shown, np.nan), c.style, color=colour, lw=lw, marker=marker,
            markevery=(int(np.argmax(meas & inside)) % every, every), ms=4, label=c.legend_label(), gid="measured")
    if c.sigma is not None:
        lo, hi = band_limits(values, np.asarray(c.sigma, dtype=np.float64))
        lo = np.where(lo > 0, lo, np.nan)
        ax.fill_between(deg, lo, hi, where=meas, color=colour, alpha=0.20, lw=0, interpolate=False)
        if filled.any():
            ax.fill_between(deg, lo, hi, where=filled, color=colour, alpha=0.07, lw=0)
    return bool(filled.any())


def draw_curves(
    ax: Any,
    curves: Sequence[Curve],
    *,
    log_theta: bool = False,
    theta_range_deg: tuple[float, float] | None = None,
    legend: str = "right",
    title: str | None = None,
) -> Any:
    """p(θ) of ``curves`` on a log axis against θ in degrees, into the matplotlib axes ``ax``; the
    legend outside the axes, to the ``"right"`` or ``"below"``.  Returns ``ax``.

    Raises:
        ValueError: when ``curves`` is empty.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from matplotlib.ticker import FuncFormatter, LogFormatterMathtext, LogLocator, MaxNLocator, NullFormatter

    if not curves:
        raise ValueError("curves is empty: nothing to plot")
    x0, x1 = theta_limits(curves, log_theta=log_theta, theta_range_deg=theta_range_deg)
    spans = _measured_spans(curves)
    for a, b in spans:
        ax.axvspan(a, b, color="0.5", alpha=0.10, lw=0, zorder=0)
    any_band = any_fill = False
    lo_all: list[float] = []
    hi_all: list[float] = []
    for i in _order(curves):
        c = curves[i]
        deg = np.degrees(np.asarray(c.theta, dtype=np.float64))
        values = np.asarray(c.values, dtype=np.float64)
        inside = (deg >= x0) & (deg <= x1)
        pos = values[inside & (values > 0)]
        if pos.size:  # the curves in view set the p axis, not a vague band or the far fill
            lo_all.append(float(pos.min()))
            hi_all.append(float(pos.max()))
        any_fill |= _draw_one(ax, c, _colour(c, i), inside)
        any_band |= c.sigma is not None and not c.reference
    ax.set_yscale("log")
    if log_theta:
        ax.set_xscale("log")
        ax.xaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
        ax.xaxis.set_minor_formatter(NullFormatter())
    else:
        ax.xaxis.set_major_locator(MaxNLocator(nbins=8, steps=[1, 2, 2.5, 5, 10]))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}°"))
    ax.set_xlim(x0, x1)
    if lo_all:
        ax.set_ylim(*decade_limits(min(lo_all), max(hi_all)))
    ax.yaxis.set_major_locator(LogLocator(base=10, numticks=MAX_DECADES + 2))
    ax.yaxis.set_major_formatter(LogFormatterMathtext(base=10, labelOnlyBase=True))
    ax.yaxis.set_minor_locator(LogLocator(base=10, subs=[float(k) for k in range(2, 10)], numticks=12 * MAX_DECADES))
    ax.yaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("scattering angle θ (degrees" + (", log scale)" if log_theta else ")"))
    ax.set_ylabel("p(θ)  [sr⁻¹, ∫p dω = 1]")
    ax.grid(True, which="major", alpha=0.35)
    ax.grid(True, which="minor", alpha=0.12)
    handles, labels = ax.get_legend_handles_labels()
    if any_band:
        handles.append(Patch(color="0.4", alpha=0.3, lw=0))
        labels.append(BAND_LABEL)
    if spans:
        handles.append(Patch(color="0.5", alpha=0.15, lw=0))
        labels.append(MEASURED_LABEL + ", " + "; ".join(f"{a:.1f}–{b:.1f}°" for a, b in spans))
    if any_fill:
        handles.append(Line2D([], [], ls=FILL_STYLE, color="0.3", alpha=FILL_ALPHA))
        labels.append(EXTRAPOLATED_LABEL)
    if legend == "below":
        ax.legend(handles, labels, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2,
                  frameon=False)
    else:
        ax.legend(handles, labels, fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
                  frameon=False)
    if title:
        ax.set_title(title, fontsize=10)
    return ax


def draw_polar(pax: Any, curves: Sequence[Curve], *, title: str | None = None, legend: bool = False) -> Any:
    """log₁₀ p as radius on the polar axes ``pax`` (rings labelled in sr⁻¹), forward scattering to the
    right, both halves of the plane of scattering; the fill dashed and lighter; ``legend``: a legend
    to the right of the axes.  Returns ``pax``."""
    from matplotlib.lines import Line2D

    if not curves:
        raise ValueError("curves is empty: nothing to plot")
    pos = [np.asarray(c.values, float)[np.asarray(c.values, float) > 0] for c in curves]
    pos = [v for v in pos if v.size]
    top = math.ceil(math.log10(max(float(v.max()) for v in pos))) if pos else 1
    bottom = math.floor(math.log10(min(float(v.min()) for v in pos))) if pos else top - 4
    bottom = max(bottom, top - 8)  # at most 8 decades of rings
    for i in _order(curves):
        c = curves[i]
        theta = np.asarray(c.theta, dtype=np.float64)
        radius = np.log10(np.clip(np.asarray(c.values, dtype=np.float64), 10.0**bottom, None)) - bottom
        meas = np.ones(theta.size, bool) if c.measured is None or c.reference else np.asarray(c.measured, bool)
        # mirror to show the full plane of scattering: the phase function is axially symmetric
        full_t = np.concatenate([theta, 2 * np.pi - theta[::-1]])
        full_r = np.concatenate([radius, radius[::-1]])
        full_m = np.concatenate([meas, meas[::-1]])
        colour = _colour(c, i)
        lw = 1.0 if c.reference else 0.6 * CHANNEL_WIDTHS.get(c.channel or "", 1.4)
        if c.reference:
            pax.plot(full_t, full_r, ":", color=colour, lw=lw, label=c.legend_label())
            continue
        if not full_m.all():
            pax.plot(full_t, np.where(fill_mask(full_m), full_r, np.nan), FILL_STYLE, color=colour,
                     alpha=FILL_ALPHA, lw=lw, gid="fill")
        pax.plot(full_t, np.where(full_m, full_r, np.nan), c.style, color=colour, lw=lw, gid="measured",
                 label=c.legend_label())
    pax.set_theta_zero_location("E")
    rings = np.arange(1, top - bottom + 1)  # the centre (10^bottom and below) stays unlabelled
    pax.set_rticks(rings)
    pax.set_yticklabels([ring_label(bottom + int(k)) for k in rings], fontsize=7)
    pax.set_ylim(0, top - bottom)
    pax.set_rlabel_position(67.5)  # between the forward lobe and the ring of 90°
    pax.set_title(title or "p(θ) on a log radius (rings in sr⁻¹), forward to the right", fontsize=9, pad=16)
    if legend:
        handles, labels = pax.get_legend_handles_labels()
        if any(not c.reference and c.measured is not None and not np.all(c.measured) for c in curves):
            handles.append(Line2D([], [], ls=FILL_STYLE, color="0.3", alpha=FILL_ALPHA))
            labels.append(EXTRAPOLATED_LABEL)
        pax.legend(handles, labels, fontsize=7, loc="upper left", bbox_to_anchor=(1.08, 1.0), frameon=False)
    return pax


def draw_phase_functions(
    fig: Any,
    curves: Sequence[Curve],
    *,
    title: str | None = None,
    polar: bool = True,
    log_theta: bool = False,
    theta_range_deg: tuple[float, float] | None = None,
) -> tuple[Any, Any | None]:
    """Draw ``curves`` into the matplotlib ``Figure`` ``fig``: the log-p curves (:func:`draw_curves`) and,
    with ``polar``, the polar plot beside them (:func:`draw_polar`); returns (axes, polar axes or None).

    Raises:
        ValueError: when ``curves`` is empty.
    """
    if not curves:
        raise ValueError("curves is empty: nothing to plot")
    ax = fig.add_subplot(1, 2 if polar else 1, 1)
    draw_curves(ax, curves, log_theta=log_theta, theta_range_deg=theta_range_deg,
                legend="below" if polar else "right", title=title)
    pax = draw_polar(fig.add_subplot(1, 2, 2, projection="polar"), curves) if polar else None
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    return ax, pax


def ring_label(exponent: int) -> str:
    """The label of the polar ring at p = 10^exponent sr⁻¹."""
    return f"10$^{{{exponent}}}$"


def new_figure(polar: bool) -> Any:
    """A figure of the size and layout of :func:`plot_phase_functions` (two panels with ``polar``)."""
    from matplotlib.figure import Figure

    return Figure(figsize=(12.8, 6.0) if polar else (8.4, 4.6), layout="constrained")


def plot_phase_functions(
    curves: Sequence[Curve],
    path: str | Path,
    *,
    title: str | None = None,
    polar: bool = True,
    log_theta: bool = False,
    dpi: int = 110,
) -> Path:
    """Write a PNG of :func:`draw_phase_functions` to ``path``; returns the path."""
    path = Path(path)
    fig = new_figure(polar)
    draw_phase_functions(fig, curves, title=title, polar=polar, log_theta=log_theta)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, format="png")
    return path


def render_png(
    curves: Sequence[Curve], *, title: str | None = None, polar: bool = True, log_theta: bool = False,
    dpi: int = 110,
) -> bytes:
    """PNG bytes of :func:`draw_phase_functions` (no pyplot state: safe in threads with one figure each)."""
    fig = new_figure(polar)
    draw_phase_functions(fig, curves, title=title, polar=polar, log_theta=log_theta)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format="png")
    return buf.getvalue()


def plot_result(
    result: Any,
    path: str | os.PathLike[str] | None = None,
    *,
    channels: Sequence[str] | None = None,
    log_theta: bool = False,
    polar: bool = False,
    ax: Any = None,
    truth: Mapping[Any, Any] | None = None,
    title: str | None = None,
    theta_range_deg: tuple[float, float] | None = None,
    dpi: int = 150,
) -> Any:
    """``ExtractionResult.plot``: the result's curves (``channels`` only, when given) on a log-p axis
    against θ (``log_theta``: a log angle axis), or as a polar plot (``polar``), into ``ax`` (a polar one
    for ``polar``) or a new figure; written as PNG to ``path`` when given.  Returns the ``Figure``."""
    curves = result_curves(result, channels=channels, truth=truth)
    title = result_title(result) if title is None else title
    if ax is None:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(6.4, 6.4) if polar else (8.4, 4.6), layout="constrained")
        ax = fig.add_subplot(projection="polar" if polar else None)
    elif polar and getattr(ax, "name", "") != "polar":
        raise ValueError("polar=True needs polar axes: ax = fig.add_subplot(projection='polar')")
    fig = ax.figure
    if polar:
        draw_polar(ax, curves, title=title, legend=True)
    else:
        draw_curves(ax, curves, log_theta=log_theta, theta_range_deg=theta_range_deg, title=title)
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=dpi, format="png", bbox_inches="tight")
    return fig
