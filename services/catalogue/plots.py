"""Plot images of catalogue versions (matplotlib, Agg backend, PNG bytes), drawn by
:mod:`phasecat.pipelines.plotting` with the conventions of every Phasecat figure.

Left: p(θ) on a log axis (labelled decades) against θ in degrees over the measured range and a margin of
the fill, with the ±1σ band, measured samples solid and extrapolated ones dashed and lighter, the
measured range shaded, the legend below the axes.  Right: a polar plot of log₁₀ p(θ) (forward
scattering to the right).
"""

from __future__ import annotations

import io
import threading
from collections import OrderedDict
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from phasecat.pipelines.plotting import Curve, draw_phase_functions  # noqa: E402
from phasecat.schemas.catalogue import PhaseFunctionVersionPublic  # noqa: E402

_cache: OrderedDict[tuple[str, ...], bytes] = OrderedDict()
_cache_lock = threading.Lock()
_plot_lock = threading.Lock()  # matplotlib's global state is not thread-safe
_CACHE_SIZE = 128
#: samples drawn per curve at most: a plot's cost stays bounded whatever the table's length
MAX_PLOT_POINTS = 4000


def _thin(n: int) -> np.ndarray:
    """Indices of at most MAX_PLOT_POINTS of n samples, first and last kept (evenly spaced in index)."""
    if n <= MAX_PLOT_POINTS:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, MAX_PLOT_POINTS).round().astype(int))


def _curves(versions: Sequence[PhaseFunctionVersionPublic]) -> list[Curve]:
    """One curve per version, thinned to at most MAX_PLOT_POINTS samples."""
    curves = []
    for v in versions:
        t = v.table
        keep = _thin(len(t.theta))
        curves.append(Curve(
            label=f"{t.channel.value} v{v.version}", theta=np.asarray(t.theta)[keep],
            values=np.asarray(t.values)[keep],
            sigma=None if t.sigma is None else np.asarray(t.sigma)[keep],
            measured=None if t.measured is None else np.asarray(t.measured, bool)[keep],
            channel=t.channel.value, g=t.g,
        ))
    return curves


def _draw(fig: Figure, versions: Sequence[PhaseFunctionVersionPublic], title: str) -> None:
    draw_phase_functions(fig, _curves(versions), title=title or None, polar=True)


def plot_png(versions: Sequence[PhaseFunctionVersionPublic], *, title: str = "", dpi: int = 90) -> bytes:
    """PNG of one or more versions (one curve per channel); cached by content and status."""
    if not versions:
        raise ValueError("nothing to plot: versions is empty")
    key = (title, str(dpi), *(f"{v.content_sha256}:{v.version}:{v.status.value}" for v in versions))
    with _cache_lock:
        if key in _cache:
            _cache.move_to_end(key)
            return _cache[key]
    with _plot_lock:
        fig = plt.figure(figsize=(11, 5.2), layout="constrained")
        try:
            _draw(fig, versions, title)
            buf = io.BytesIO()
            fig.savefig(buf, format="png", dpi=dpi)
        finally:
            plt.close(fig)
    data = buf.getvalue()
    with _cache_lock:
        _cache[key] = data
        while len(_cache) > _CACHE_SIZE:
            _cache.popitem(last=False)
    return data
