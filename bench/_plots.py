"""The figure style every benchmark plot shares: Agg backend, log-log grid, labels, legend, 110 dpi PNG."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def figure(figsize: tuple[float, float]) -> tuple[Any, Any]:
    """A new (figure, axes) drawn off-screen (no display needed)."""
    import matplotlib  # lazy: only the plotting step of a benchmark needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=figsize)


def save(fig: Any, ax: Any, path: Path, *, xlabel: str, ylabel: str, title: str, legend_size: float = 7,
         legend_loc: str = "best") -> None:
    """Label ``ax``, add the grid and legend, write ``fig`` to ``path`` (PNG, 110 dpi) and close it."""
    import matplotlib.pyplot as plt

    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=legend_size, loc=legend_loc)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
