"""Pictures of phase functions: a log-scale curve against angle and a polar plot (as in the paper's Fig. 5).

One module draws every phase-function figure in Phasecat (the extraction plot of the CLI and the demo,
the catalogue's ``plot.png``, reports), so the conventions are the same everywhere:

* θ in degrees on the axis, p in sr⁻¹ with ∫p dω = 1 stated on the label;
* the band is **±1σ** (68 %) of the stated per-angle uncertainty, and the legend says so; its lower
  edge is p / (1 + σ/p) — p − σ to first order, but never zero — so that a vague extrapolation does
  not drag a log axis down by decades;
* measured samples solid, extrapolated (model-filled) samples dotted, the measured θ range shaded
  (and named in the legend);
* each channel has its own colour *and* marker and line width, so identical channels drawn on top of
  each other stay distinguishable;
* a label can carry g with its uncertainty and the part of it that rests on measured angles;
* the polar plot shows log₁₀ p as radius with labelled rings (values in sr⁻¹), forward scattering to
  the right.

:func:`draw_phase_functions` draws into a given matplotlib ``Figure`` (for callers that manage their
own figures, locks or caches); :func:`plot_phase_functions` writes a PNG file and
:func:`render_png` returns PNG bytes.  :func:`curve_from_table` makes a :class:`Curve` from a
``PhaseFunctionTable``.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phasecat.schemas import CHANNELS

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
EXTRAPOLATED_LABEL = "dotted: extrapolated (model fill)"


@dataclass(frozen=True)
class Curve:
    """One curve to draw: θ in radians, p in sr⁻¹ (∫p dω = 1), σ the 1σ per angle (same unit).

    ``g``, ``g_std``, ``g_measured``: when given, the label states g ± g_std and the part of g over
    the measured angles.  ``style``: a matplotlib line style for the measured (or whole) curve; "--"
    marks a reference such as the truth."""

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
                     g_measured: float | None = None) -> Curve:
    """A :class:`Curve` from a ``PhaseFunctionTable`` (its θ, values, σ, measured mask, channel, g)."""
    ch = getattr(table.channel, "value", table.channel)
    return Curve(
        label=label or str(ch),
        theta=np.asarray(table.theta, float),
        values=np.asarray(table.values, float),
        sigma=None if table.sigma is None else np.asarray(table.sigma, float),
        measured=None if table.measured is None else np.asarray(table.measured, bool),
        channel=str(ch),
        style=style,
        g=getattr(table, "g", None),
        g_std=g_std,
        g_measured=g_measured,
    )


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
        if c.measured is None or c.style == "--":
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
    return sorted(range(len(curves)), key=lambda i: (curves[i].style == "--", rank.get(curves[i].channel or "", 3), i))


def draw_phase_functions(
    fig: Any,
    curves: Sequence[Curve],
    *,
    title: str | None = None,
    theta_max_deg: float = 180.0,
    polar: bool = True,
) -> tuple[Any, Any | None]:
    """Draw ``curves`` into the matplotlib ``Figure`` ``fig``; returns (log axes, polar axes or None).

    Raises:
        ValueError: when ``curves`` is empty.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    if not curves:
        raise ValueError("curves is empty: nothing to plot")
    ncols = 2 if polar else 1
    ax = fig.add_subplot(1, ncols, 1)
    lo_all: list[float] = []
    hi_all: list[float] = []
    spans = _measured_spans(curves)
    for a, b in spans:
        ax.axvspan(a, b, color="0.5", alpha=0.10, lw=0, zorder=0)
    any_band = any_extrapolated = False
    for i in _order(curves):
        c = curves[i]
        theta = np.asarray(c.theta, dtype=np.float64)
        values = np.asarray(c.values, dtype=np.float64)
        deg = np.degrees(theta)
        inside = deg <= theta_max_deg
        colour = _colour(c, i)
        ref = c.style == "--"
        lw = 1.2 if ref else CHANNEL_WIDTHS.get(c.channel or "", 1.4)
        marker = None if ref else CHANNEL_MARKERS.get(c.channel or "")
        every = max(1, int(np.sum(inside)) // 14)
        pos = values[inside & (values > 0)]
        if pos.size:
            lo_all.append(float(pos.min()))
            hi_all.append(float(pos.max()))
        shown = np.where(values > 0, values, np.nan)
        if c.measured is not None and np.any(~np.asarray(c.measured, dtype=bool)):
            meas = np.asarray(c.measured, dtype=bool)
            # the dotted extrapolation includes the boundary samples, so the two parts meet
            edge = meas & ~(np.roll(meas, 1) & np.roll(meas, -1))
            ax.plot(deg, np.where(~meas | edge, shown, np.nan), ":", color=colour, lw=max(1.0, 0.7 * lw))
            ax.plot(deg, np.where(meas, shown, np.nan), c.style, color=colour, lw=lw, marker=marker,
                    markevery=every, ms=4, label=c.legend_label())
            any_extrapolated = True
        else:
            ax.plot(deg, shown, c.style, color=colour, lw=lw, marker=marker, markevery=every, ms=4,
                    label=c.legend_label())
        if c.sigma is not None and not ref:
            lo, hi = band_limits(values, np.asarray(c.sigma, dtype=np.float64))
            ax.fill_between(deg, np.where(lo > 0, lo, np.nan), hi, color=colour, alpha=0.18, lw=0)
            any_band = True
    ax.set_yscale("log")
    ax.set_xlim(0, theta_max_deg)
    if lo_all:
        # the curves set the axis, not a vague band
        ax.set_ylim(0.3 * min(lo_all), 3.0 * max(hi_all))
    ax.set_xlabel("scattering angle θ (degrees)")
    ax.set_ylabel("p(θ)  [sr⁻¹, ∫p dω = 1]")
    ax.grid(True, which="both", alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if any_band:
        handles.append(Patch(color="0.4", alpha=0.3, lw=0))
        labels.append(BAND_LABEL)
    if spans:
        handles.append(Patch(color="0.5", alpha=0.15, lw=0))
        labels.append(MEASURED_LABEL + ", " + "; ".join(f"{a:.1f}–{b:.1f}°" for a, b in spans))
    if any_extrapolated:
        handles.append(Line2D([], [], ls=":", color="0.3"))
        labels.append(EXTRAPOLATED_LABEL)
    # below the axes: a legend of six or more entries would hide the curves it explains
    ax.legend(handles, labels, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2,
              frameon=False)
    if title:
        ax.set_title(title, fontsize=10)

    pax = None
    if polar:
        pax = fig.add_subplot(1, 2, 2, projection="polar")
        top = math.ceil(math.log10(max(hi_all))) if hi_all else 1
        bottom = math.floor(math.log10(min(lo_all))) if lo_all else top - 4
        bottom = max(bottom, top - 8)  # at most 8 decades of rings
        for i in _order(curves):
            c = curves[i]
            theta = np.asarray(c.theta, dtype=np.float64)
            values = np.asarray(c.values, dtype=np.float64)
            radius = np.log10(np.clip(values, 10.0**bottom, None)) - bottom
            # mirror to show the full plane of scattering: the phase function is axially symmetric
            full_t = np.concatenate([theta, 2 * np.pi - theta[::-1]])
            full_r = np.concatenate([radius, radius[::-1]])
            ref = c.style == "--"
            pax.plot(full_t, full_r, c.style, color=_colour(c, i),
                     lw=1.0 if ref else 0.6 * CHANNEL_WIDTHS.get(c.channel or "", 1.4))
        pax.set_theta_zero_location("E")
        rings = np.arange(1, top - bottom + 1)  # the centre (10^bottom and below) stays unlabelled
        pax.set_rticks(rings)
        pax.set_yticklabels([ring_label(bottom + int(k)) for k in rings], fontsize=7)
        pax.set_ylim(0, top - bottom)
        pax.set_rlabel_position(67.5)  # between the forward lobe and the ring of 90°
        pax.set_title("p(θ) on a log radius (rings in sr⁻¹), forward to the right", fontsize=9)
    fig.tight_layout()
    return ax, pax


def ring_label(exponent: int) -> str:
    """The label of the polar ring at p = 10^exponent sr⁻¹."""
    return f"10$^{{{exponent}}}$"


def _figure(polar: bool) -> Any:
    from matplotlib.figure import Figure

    return Figure(figsize=(6.4 * (2 if polar else 1), 6.0))


def plot_phase_functions(
    curves: Sequence[Curve],
    path: str | Path,
    *,
    title: str | None = None,
    theta_max_deg: float = 180.0,
    polar: bool = True,
    dpi: int = 110,
) -> Path:
    """Write a PNG of :func:`draw_phase_functions` to ``path``; returns the path."""
    path = Path(path)
    fig = _figure(polar)
    draw_phase_functions(fig, curves, title=title, theta_max_deg=theta_max_deg, polar=polar)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, format="png")
    return path


def render_png(
    curves: Sequence[Curve], *, title: str | None = None, theta_max_deg: float = 180.0, polar: bool = True,
    dpi: int = 110,
) -> bytes:
    """PNG bytes of :func:`draw_phase_functions` (no pyplot state: safe in threads with one figure each)."""
    fig = _figure(polar)
    draw_phase_functions(fig, curves, title=title, theta_max_deg=theta_max_deg, polar=polar)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format="png")
    return buf.getvalue()
