"""``ExtractionResult.to_csv`` and ``.to_dataframe``: one row per channel and sample, units stated; pandas
optional (a missing pandas names the extra); the schemas import neither matplotlib nor pandas."""

from __future__ import annotations

import csv
import io
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from phasecat.schemas import ExtractionResult, PhaseFunctionTable

COLUMNS = ["channel", "theta_deg", "theta_rad", "p_sr", "sigma_sr", "measured"]


def _result() -> ExtractionResult:
    th = np.linspace(0.0, math.pi, 37)
    p = np.full(th.size, 1 / (4 * math.pi))
    measured = (th > 0.1) & (th < 1.0)
    return ExtractionResult(
        method="exact", algorithm_version="t", medium="milk",
        channels=[PhaseFunctionTable(channel="R", theta=th.tolist(), values=p.tolist(), sigma=(0.1 * p).tolist(),
                                     measured=measured.tolist(), g=0.0),
                  PhaseFunctionTable(channel="B", theta=th.tolist(), values=p.tolist(), g=0.0)])


def test_csv_rows_columns_and_units(tmp_path) -> None:  # type: ignore[no-untyped-def]
    res = _result()
    text = res.to_csv(tmp_path / "out" / "p.csv")
    assert (tmp_path / "out" / "p.csv").read_text(encoding="utf-8") == text
    comments = [ln for ln in text.splitlines() if ln.startswith("#")]
    joined = "\n".join(comments)
    assert "sr⁻¹" in joined and "∫p dω = 1" in joined and "degrees" in joined and "radians" in joined
    assert "method exact" in joined and "medium milk" in joined
    rows = list(csv.DictReader(io.StringIO("\n".join(ln for ln in text.splitlines() if not ln.startswith("#")))))
    assert list(rows[0]) == COLUMNS and len(rows) == 2 * 37
    r = [row for row in rows if row["channel"] == "R"]
    b = [row for row in rows if row["channel"] == "B"]
    t = res.table("R")
    assert [float(row["theta_rad"]) for row in r] == t.theta
    assert [float(row["theta_deg"]) for row in r] == pytest.approx(np.degrees(t.theta).tolist(), rel=1e-15)
    assert [float(row["p_sr"]) for row in r] == t.values and [float(row["sigma_sr"]) for row in r] == t.sigma
    assert [row["measured"] == "true" for row in r] == t.measured
    assert all(row["sigma_sr"] == "" and row["measured"] == "true" for row in b)  # no σ, no mask: all data


def test_dataframe_matches_the_csv() -> None:
    import pandas as pd
    res = _result()
    df = res.to_dataframe()
    assert list(df.columns) == COLUMNS and len(df) == 74
    assert df["measured"].dtype == bool and df["p_sr"].dtype == np.float64
    assert df.loc[df.channel == "B", "sigma_sr"].isna().all()
    assert "sr⁻¹" in df.attrs["units"]["p_sr"]
    from_csv = pd.read_csv(io.StringIO(res.to_csv()), comment="#")
    assert np.array_equal(from_csv["p_sr"].to_numpy(), df["p_sr"].to_numpy())
    assert from_csv["measured"].tolist() == df["measured"].tolist()


def test_dataframe_without_pandas_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pandas", None)  # what `import pandas` meets where it is not installed
    with pytest.raises(ImportError, match=r"pip install 'phasecat\[pandas\]'"):
        _result().to_dataframe()


def test_schemas_and_csv_stay_light() -> None:
    """Importing the schemas and writing CSV loads neither matplotlib nor pandas; plotting loads matplotlib."""
    code = ("import sys; from tests.unit.test_result_views import _result; r = _result(); r.to_csv(); "
            "heavy = [m for m in ('matplotlib', 'pandas') if m in sys.modules]; assert not heavy, heavy; "
            "r.plot(); assert 'matplotlib' in sys.modules and 'matplotlib.pyplot' not in sys.modules")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         cwd=Path(__file__).resolve().parents[2])
    assert out.returncode == 0, out.stderr


def test_the_named_extra_installs_pandas() -> None:
    import tomllib

    from phasecat.pipelines.result_tables import PANDAS_HINT

    project = tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())["project"]
    assert PANDAS_HINT == "pip install 'phasecat[pandas]'"
    assert any(d.startswith("pandas") for d in project["optional-dependencies"]["pandas"])
