"""Pictures of phase functions: a log-scale curve against angle and a polar plot (as in the paper's Fig. 5).

One function draws every phase-function figure in Phasecat (demo, extraction, catalogue), so the look
and the conventions (degrees on the axis, ∫p dω = 1 stated on the label) stay the same everywhere.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: Colours of the R, G, B channels and of anything else.
CHANNEL_COLOURS = {"R": "#d62728", "G": "#2ca02c", "B": "#1f77b4"}


@dataclass(frozen=True)
class Curve:
    """One curve to draw: θ in radians, p in sr⁻¹ (∫p dω = 1)."""

    label: str
    theta: np.ndarray
    values: np.ndarray
    sigma: np.ndarray | None = None
    measured: np.ndarray | None = None
    channel: str | None = None
    style: str = "-"
    extra: dict[str, object] = field(default_factory=dict)


def _colour(curve: Curve, index: int) -> str:
    if curve.channel in CHANNEL_COLOURS:
        return CHANNEL_COLOURS[curve.channel]
    return f"C{index % 10}"


def plot_phase_functions(
    curves: Sequence[Curve],
    path: str | Path,
    *,
    title: str | None = None,
    theta_max_deg: float = 180.0,
    polar: bool = True,
    dpi: int = 110,
) -> Path:
    """Write a PNG: log p(θ) against θ in degrees (uncertainty bands, measured range solid,
    extrapolation dotted) and, when ``polar``, a polar plot of log10 p.  Returns the path."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if not curves:
        raise ValueError("curves is empty: nothing to plot")
    path = Path(path)
    ncols = 2 if polar else 1
    fig = plt.figure(figsize=(6.2 * ncols, 4.6))
    ax = fig.add_subplot(1, ncols, 1)
    positive_min = np.inf
    for i, c in enumerate(curves):
        theta = np.asarray(c.theta, dtype=np.float64)
        values = np.asarray(c.values, dtype=np.float64)
        deg = np.degrees(theta)
        colour = _colour(c, i)
        pos = values[values > 0]
        if pos.size:
            positive_min = min(positive_min, float(pos.min()))
        if c.measured is not None and np.any(~np.asarray(c.measured, dtype=bool)):
            meas = np.asarray(c.measured, dtype=bool)
            ax.semilogy(deg, np.where(meas, np.nan, values), ":", color=colour, lw=1.0, alpha=0.8)
            ax.semilogy(deg, np.where(meas, values, np.nan), c.style, color=colour, lw=1.6, label=c.label)
        else:
            ax.semilogy(deg, values, c.style, color=colour, lw=1.4, label=c.label)
        if c.sigma is not None:
            sigma = np.asarray(c.sigma, dtype=np.float64)
            lo = np.clip(values - 2 * sigma, values * 1e-3, None)
            ax.fill_between(deg, lo, values + 2 * sigma, color=colour, alpha=0.2, lw=0)
    ax.set_xlim(0, theta_max_deg)
    ax.set_xlabel("scattering angle θ (degrees)")
    ax.set_ylabel("p(θ)  [sr⁻¹, ∫p dω = 1]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    if title:
        ax.set_title(title, fontsize=10)

    if polar:
        pax = fig.add_subplot(1, 2, 2, projection="polar")
        floor = np.log10(max(positive_min, 1e-12))
        for i, c in enumerate(curves):
            theta = np.asarray(c.theta, dtype=np.float64)
            values = np.asarray(c.values, dtype=np.float64)
            radius = np.log10(np.clip(values, 10**floor, None)) - floor
            # Mirror to show the full plane of scattering: the phase function is axially symmetric.
            full_t = np.concatenate([theta, 2 * np.pi - theta[::-1]])
            full_r = np.concatenate([radius, radius[::-1]])
            pax.plot(full_t, full_r, c.style, color=_colour(c, i), lw=1.2)
        pax.set_theta_zero_location("E")  # type: ignore[attr-defined]  # PolarAxes
        pax.set_title(f"polar plot, radius = log10 p {-floor:+.1f}", fontsize=9)
        pax.set_yticklabels([])
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
