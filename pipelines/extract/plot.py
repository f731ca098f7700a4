"""The extraction figure: each channel's curve with its ±1σ band, the measured range shaded, g with
its uncertainty in the legend (log scale), and a polar plot — drawn by :mod:`phasecat.pipelines.plotting`."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from phasecat.pipelines.plotting import Curve, plot_phase_functions, result_curves, result_title
from phasecat.schemas import ExtractionResult


def extraction_curves(result: ExtractionResult, *, truth: Mapping[Any, Any] | None = None) -> list[Curve]:
    """One curve per channel (g ± g_std and its measured part from the diagnostics), and the truth
    dotted when ``truth`` maps channels to phase models (anything with ``pdf(theta)``) or tables."""
    return result_curves(result, truth=truth)


def plot_extraction(
    result: ExtractionResult, path: str | Path, *, truth: Mapping[Any, Any] | None = None
) -> Path:
    """Write a PNG of ``result`` (see :func:`extraction_curves`) with the polar plot beside it.  Returns
    the path."""
    return plot_phase_functions(extraction_curves(result, truth=truth), path, title=extraction_title(result))


def extraction_title(result: ExtractionResult) -> str:
    """The figure's title: the method and, on a second line, every error-severity flag with its channels
    (a curve that must not be trusted says so on its own picture)."""
    return result_title(result)
