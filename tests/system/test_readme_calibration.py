"""The README's calibration example recovers T(θ) within 2σ, and the README shows what it recovers.

The calibration commands of the README's "Calibrating a real rig" block (up to ``calibrate show``) run
as written in a temporary folder; the response in ``work/rig.yaml`` must hold the truth 1 − 0.3 sin²θ within
2σ at 10°–60°, and the table of recovered values the README prints must be what ``calibrate show``
prints (to its rounding).
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from phasecat.pipelines.calibration.response import response_function
from phasecat.schemas import RigCalibration

README = Path(__file__).resolve().parents[2] / "README.md"
ANGLES = (10, 20, 30, 40, 50, 60)

pytestmark = [pytest.mark.slow, pytest.mark.integration]


def _calibration_commands() -> str:
    text = README.read_text("utf-8")
    block = next(b for b in re.findall(r"```bash\n(.*?)```", text, re.S) if "calibrate screen" in b)
    head, _, _ = block.partition("phasecat calibrate show work/rig.yaml")
    return "mkdir -p work\n" + head + "phasecat calibrate show work/rig.yaml\n"


def _readme_table() -> dict[int, tuple[float, float]]:
    row = next(ln for ln in README.read_text("utf-8").splitlines() if ln.startswith("| recovered T(θ)"))
    cells = [c.strip() for c in row.strip("|").split("|")[1:]]
    return {a: (float(v), float(s)) for a, (v, s) in zip(ANGLES, (c.split(" ± ") for c in cells), strict=True)}


def test_readme_calibration_recovers_the_screen_response(tmp_path: Path) -> None:
    env_path = f"{Path(sys.executable).parent}"
    out = subprocess.run(["bash", "-euo", "pipefail", "-c", f"export PATH={env_path}:$PATH\n{_calibration_commands()}"],
                         cwd=tmp_path, text=True, capture_output=True, timeout=1200)
    assert out.returncode == 0, out.stderr[-3000:]
    cal = RigCalibration.model_validate({"depth_mm": 10.0, **yaml.safe_load((tmp_path / "work" / "rig.yaml").read_text())})
    assert cal.screen_response is not None
    t = response_function(cal.screen_response)
    assert t is not None
    th = np.radians(ANGLES)
    values = t(th)
    sigma = np.interp(th, np.asarray(cal.screen_response.theta), np.asarray(cal.screen_response.sigma))
    truth = 1 - 0.3 * np.sin(th) ** 2
    z = (values - truth) / sigma
    assert np.all(np.abs(z) <= 2.0), dict(zip(ANGLES, np.round(z, 2), strict=True))
    shown = {int(m.group(1)): (float(m.group(2)), float(m.group(3)))
             for m in re.finditer(r"T\(\s*(\d+)°\)\s+([0-9.]+) ± ([0-9.]+)", out.stdout)}
    for angle, (value, s) in _readme_table().items():
        v_now, s_now = shown[angle]
        assert math.isclose(value, v_now, abs_tol=0.0015) and math.isclose(s, s_now, abs_tol=0.0015), (
            f"README says T({angle}°) = {value} ± {s}, calibrate show prints {v_now} ± {s_now}")
