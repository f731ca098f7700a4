"""``phasecat calibrate geometry``: a square size or pixel pitch no camera-to-screen rig has is refused
(exit 2, one line), an unusual one is written with a warning line."""

from __future__ import annotations

from pathlib import Path

import pytest

from phasecat.services.cli import main
from phasecat.services.commands.calibrate import (
    PITCH_MM_POSSIBLE,
    PITCH_MM_USUAL,
    SQUARE_MM_POSSIBLE,
    SQUARE_MM_USUAL,
    plausibility,
)


@pytest.mark.parametrize("square", ["380", "1e9", "0.001", "nan", "inf", "-3.8", "0"])
def test_an_impossible_square_size_is_refused_before_the_fit(square: str, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "rig.yaml"
    # the image is not even read: the square size alone settles it
    assert main(["calibrate", "geometry", str(tmp_path / "board.dng"), "--pattern", "11x8", "--square-mm", square,
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("phasecat calibrate geometry: error: --square-mm = "), err
    assert "impossible for a camera-to-screen rig" in err and "millimetres" in err, err
    assert not out.exists()


def test_impossible_and_unusual_pitches() -> None:
    assert plausibility("pixel_pitch_mm", 0.0801, PITCH_MM_POSSIBLE, PITCH_MM_USUAL, "") is None
    warning = plausibility("pixel_pitch_mm", 3.0, PITCH_MM_POSSIBLE, PITCH_MM_USUAL, "")
    assert warning is not None and warning.startswith("warning: pixel_pitch_mm = 3 mm is unusual"), warning
    with pytest.raises(ValueError, match=r"pixel_pitch_mm = 8.01 mm is impossible"):
        plausibility("pixel_pitch_mm", 8.01, PITCH_MM_POSSIBLE, PITCH_MM_USUAL, "")
    with pytest.raises(ValueError, match=r"pixel_pitch_mm = 0.0001 mm is impossible"):
        plausibility("pixel_pitch_mm", 1e-4, PITCH_MM_POSSIBLE, PITCH_MM_USUAL, "")
    assert plausibility("--square-mm", 3.8, SQUARE_MM_POSSIBLE, SQUARE_MM_USUAL, "") is None
    assert "unusual" in (plausibility("--square-mm", 0.38, SQUARE_MM_POSSIBLE, SQUARE_MM_USUAL, "") or "")
