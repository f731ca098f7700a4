"""An extraction result as a table, one row per channel and sample: CSV text (``ExtractionResult.to_csv``)
and a pandas ``DataFrame`` (``ExtractionResult.to_dataframe``; pandas is the optional ``[pandas]`` extra).

Columns: ``channel``, ``theta_deg``, ``theta_rad``, ``p_sr`` (p in sr⁻¹, ∫p dω = 1), ``sigma_sr`` (its 1σ,
sr⁻¹; empty where the table states none), ``measured`` (true where the value is data, false where it is
the model fill).  The CSV starts with ``#`` comment lines stating the units and the result's method.
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import Any

#: the columns, in order
COLUMNS = ("channel", "theta_deg", "theta_rad", "p_sr", "sigma_sr", "measured")
UNITS = {
    "theta_deg": "scattering angle, degrees",
    "theta_rad": "scattering angle, radians",
    "p_sr": "phase function p(θ), sr⁻¹, normalised so that ∫p dω = 1 over the sphere",
    "sigma_sr": "standard deviation (1σ) of p_sr, sr⁻¹ (empty: not stated)",
    "measured": "true where p is measured data, false where it is the model fill",
}
PANDAS_HINT = "pip install 'phasecat[pandas]'"


def result_rows(result: Any) -> list[tuple[str, float, float, float, float | None, bool]]:
    """(channel, θ in degrees, θ in radians, p, σ or None, measured) of every sample of every channel."""
    rows = []
    for t in result.channels:
        sigma = t.sigma if t.sigma is not None else [None] * len(t.theta)
        measured = t.measured if t.measured is not None else [True] * len(t.theta)
        for th, p, s, m in zip(t.theta, t.values, sigma, measured, strict=True):
            rows.append((t.channel.value, math.degrees(th), float(th), float(p), s, bool(m)))
    return rows


def result_csv(result: Any, path: str | os.PathLike[str] | None = None) -> str:
    """The CSV text of ``result`` (written to ``path`` too, when given)."""
    buf = io.StringIO()
    buf.write("# phasecat extraction result: p(θ) per colour channel, one row per sample\n")
    buf.write(f"# method {result.method.value}; algorithm {result.algorithm_version}"
              + (f"; medium {result.medium}" if result.medium else "") + "\n")
    for name, unit in UNITS.items():
        buf.write(f"# {name}: {unit}\n")
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(COLUMNS)
    for ch, deg, rad, p, s, m in result_rows(result):
        writer.writerow((ch, repr(deg), repr(rad), repr(p), "" if s is None else repr(float(s)),
                         "true" if m else "false"))
    text = buf.getvalue()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text, encoding="utf-8")
    return text


def result_dataframe(result: Any) -> Any:
    """``result`` as a pandas DataFrame of :data:`COLUMNS` (``attrs["units"]`` holds :data:`UNITS`)."""
    try:
        import pandas as pd
    except ImportError:
        raise ImportError(f"ExtractionResult.to_dataframe needs pandas, which is not installed: {PANDAS_HINT} "
                          "(or use to_csv / table arrays without it)") from None
    rows = result_rows(result)
    frame = pd.DataFrame.from_records(rows, columns=list(COLUMNS))
    frame["sigma_sr"] = frame["sigma_sr"].astype("float64")  # None → NaN
    frame["measured"] = frame["measured"].astype(bool)
    frame["channel"] = pd.Categorical(frame["channel"], categories=["R", "G", "B"])
    frame.attrs["units"] = dict(UNITS)
    return frame
