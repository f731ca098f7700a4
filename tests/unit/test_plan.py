"""The experiment planner: its recommendations for a dilute and a dense medium, its rule against the
extraction's, its refusals, and the ``phasecat plan`` command's output."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from phasecat.pipelines.plan import plan_measurement
from tests.support.photon import require_opencl

PHASECAT = str(Path(sys.executable).with_name("phasecat"))

#: The paper's medium and a screen reaching 70° at its 200 mm depth (coarse pixels keep it quick).
PAPER = dict(sigma_t=0.019, sigma_s=0.019, phase="hg:0.9", depth_mm=200.0,
             screen_radius_mm=200.0 * math.tan(math.radians(70.0)), pixel_pitch_mm=1.0)


def test_dilute_medium_needs_one_capture() -> None:
    """σt·L = 0.1: every design measures out to the screen; one capture is recommended."""
    require_opencl()
    plan = plan_measurement(sigma_t=0.001, sigma_s=0.001, phase="hg:0.9", depth_mm=100.0, screen_radius_mm=150.0,
                            pixel_pitch_mm=0.5, dilutions=(1,), captures=(1, 4), theta_wanted_deg=50.0)
    rec = plan.recommended
    assert rec is not None, plan.advice
    assert rec.design.captures == 1 and rec.design.dilution == 1.0
    assert rec.predicted_measured_deg[1] >= 50.0
    assert "one capture" in plan.advice


def test_paper_medium_recommends_a_design_past_45_degrees() -> None:
    """At the paper's density the undiluted 200 mm medium ends near 15° (multiple scattering); the
    recommended design (a dilution or a shorter path) reaches ≥ 45°, and more dilution never narrows
    the range at one depth and capture count."""
    require_opencl()
    plan = plan_measurement(**PAPER, dilutions=(1, 2, 4), depths=(200.0, 100.0, 50.0), captures=(1, 4),
                            theta_wanted_deg=45.0)
    by = {(p.design.depth_mm, p.design.dilution, p.design.captures): p for p in plan.designs}
    paper = by[(200.0, 1.0, 1)]
    assert paper.limit == "multiple_scattering"
    assert 10.0 <= paper.predicted_measured_deg[1] <= 20.0, paper.predicted_measured_deg
    rec = plan.recommended
    assert rec is not None, plan.advice
    assert rec.predicted_measured_deg[1] >= 45.0 and rec.reaches_wanted
    assert rec.design.captures == 1
    assert (rec.design.dilution, rec.design.depth_mm) != (1.0, 200.0)
    for L in (200.0, 100.0, 50.0):
        his = [by[(L, d, 1)].predicted_measured_deg[1] for d in (1.0, 2.0, 4.0)]
        assert his == sorted(his), (L, his)
    d = plan.to_dict()
    assert set(d["recommended"]) >= {"depth_mm", "dilution", "captures", "predicted_measured_deg"}
    assert len(d["designs"]) == 18


def test_nothing_reaches_says_what_would() -> None:
    """85° on a screen that ends at 70°: no design, and the advice names the screen."""
    require_opencl()
    plan = plan_measurement(**PAPER, dilutions=(1, 2), captures=(1,), theta_wanted_deg=85.0)
    assert plan.recommended is None
    assert "no design reaches 85°" in plan.advice and "screen" in plan.advice


@pytest.mark.parametrize(("field", "value"), [("sigma_t", -1.0), ("sigma_s", 0.05), ("screen_radius_mm", 0.0),
                                              ("theta_wanted_deg", 95.0), ("captures", (0,))])
def test_bad_values_are_refused_naming_the_field(field: str, value: object) -> None:
    kw: dict[str, object] = dict(PAPER, dilutions=(1,), captures=(1,))
    kw[field] = value
    with pytest.raises(ValueError, match=field):
        plan_measurement(**kw)  # type: ignore[arg-type]


def test_cli_json_shape_and_bad_input(tmp_path: Path) -> None:
    """``phasecat plan --json``: the recommended design and every design with the same fields; a
    --plot PNG; a bad value is one line, exit 2."""
    require_opencl()
    png = tmp_path / "plan.png"
    out = subprocess.run(
        [PHASECAT, "plan", "--sigma-t", "0.019", "--sigma-s", "0.019", "--phase", "hg:0.9", "--depth-mm", "200",
         "--screen-radius-mm", "550", "--pixel-pitch-mm", "2", "--dilutions", "1,2", "--captures", "1",
         "--theta-max-deg", "40", "--json", "--plot", str(png)],
        text=True, capture_output=True, timeout=300)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    keys = {"depth_mm", "dilution", "captures", "predicted_measured_deg"}
    assert keys <= set(data["recommended"])
    assert len(data["designs"]) == 2 and all(keys <= set(d) for d in data["designs"])
    lo, hi = data["recommended"]["predicted_measured_deg"]
    assert 0 < lo < hi >= 40.0
    assert data["recommended"]["dilution"] == 2.0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = subprocess.run([PHASECAT, "plan", "--sigma-t", "0.019", "--sigma-s", "0.05", "--depth-mm", "200",
                          "--screen-radius-mm", "550", "--pixel-pitch-mm", "2"], text=True, capture_output=True,
                         timeout=300)
    assert bad.returncode == 2 and bad.stdout == ""
    assert len(bad.stderr.strip().splitlines()) == 1 and "sigma_s" in bad.stderr, bad.stderr
