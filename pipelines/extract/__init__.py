"""From RAW frames to per-channel non-parametric phase functions (DESIGN.md §3–4).

Public interface (docs/architecture.md): :data:`ALGORITHM_VERSION`, :func:`extract_frame_set`,
:func:`plot_extraction`.
"""

from __future__ import annotations

from .core import ALGORITHM_VERSION, extract_frame_set
from .plot import plot_extraction

__all__ = ["ALGORITHM_VERSION", "extract_frame_set", "plot_extraction"]
