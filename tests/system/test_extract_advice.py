"""The advice of a curve that single scattering cannot explain names why no correction ran.

``phasecat synth-frame`` of HG g = 0.999 at σs·L = 0.36, then ``phasecat extract`` with the
multiple-scattering correction off: the uncorrected curve is no phase function.  With σt and σs given
the flag must say that the correction is off (and the σs·L it would have corrected), not ask for the
coefficients; without them, ask for them.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from phasecat.services.cli import main


@pytest.fixture(scope="module")
def frame(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("g0999") / "g.dng"
    assert main(["synth-frame", "--phase", "hg:0.999", "--depth-mm", "20", "--sigma-t", "0.02", "--sigma-s", "0.018",
                 "--size", "200x150", "--out", str(out)]) == 0
    return out


def _message(frame: Path, *coefficients: str) -> str:
    out = frame.with_name(f"result{len(coefficients)}.json")
    assert main(["extract", str(frame), "--depth-mm", "20", "--pixel-pitch-mm", "0.1", *coefficients,
                 "--ms-correction", "off", "--channels", "G", "--no-progress", "--out", str(out)]) == 0
    flags = json.loads(out.read_text())["quality_flags"]
    found = [q["message"] for q in flags if q["code"] == "single_scattering_inconsistent"]
    assert found, [q["code"] for q in flags]
    return str(found[0])


def test_given_coefficients_the_flag_names_the_correction_being_off(frame: Path) -> None:
    message = _message(frame, "--sigma-t", "0.02", "--sigma-s", "0.018")
    assert "give σt" not in message, message
    assert "ms_correction=off" in message and "σs·L = 0.36" in message and "σs = 0.018 mm⁻¹" in message, message


def test_without_coefficients_the_flag_asks_for_them(frame: Path) -> None:
    assert "give σt and σs" in _message(frame)
