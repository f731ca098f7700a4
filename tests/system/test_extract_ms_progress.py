"""Progress over the rounds of the multiple-scattering correction: the keyword-only callback of
``extract_frame_set`` and the bar of a real ``phasecat extract`` on stderr (hidden by --no-progress)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from phasecat.pipelines.extract import MsRound, extract_frame_set
from phasecat.schemas import ExtractionOptions
from phasecat.testing.captures import Capture
from phasecat.testing.dense import dense_capture

#: A small dense frame: 60 mm × 45 mm of screen at L = 50 mm, σt·L = 1 (the correction runs).
DEPTH_MM = 50.0
TAU = 1.0
ALBEDO = 0.95


@pytest.fixture(scope="module")
def capture(tmp_path_factory: pytest.TempPathFactory) -> Capture:
    return dense_capture(tmp_path_factory.mktemp("dense"), phase="hg:0.9", tau=TAU, albedo=ALBEDO,
                         depth_mm=DEPTH_MM, pitch_mm=0.25, size=(240, 180), ms_photons=300_000)


@pytest.mark.parametrize("ms_method", ["fit", "fixed_point"])
def test_callback_reports_every_round(capture: Capture, ms_method: str) -> None:
    rounds: list[MsRound] = []
    res = extract_frame_set(capture.frames, calibration=capture.calibration, coefficients=capture.coefficients,
                            options=ExtractionOptions(ms_correction="on", channels=["G"],
                                                      ms_method=ms_method, ms_photons=100_000),
                            ms_progress=rounds.append)
    rep = res.diagnostics[0].ms_correction
    assert rep is not None and rep.applied
    assert rep.iterations >= 1
    assert [r.round for r in rounds] == list(range(1, rep.iterations + 1))
    assert [r.rel_change for r in rounds] == pytest.approx(rep.history)
    assert all(r.channel == "G" and r.max_rounds == 16 and r.photons > 0 for r in rounds)
    totals = [r.photons_total for r in rounds]
    assert totals == sorted(totals) and 0 < totals[-1] <= rep.photons


def _phasecat_extract(cap: Capture, out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    st = TAU / DEPTH_MM
    argv = [sys.executable, "-m", "phasecat.services.cli", "extract", *map(str, cap.frames),
            "--depth-mm", str(DEPTH_MM), "--pixel-pitch-mm", "0.25", "--beam-radius-mm", "0.5",
            "--sigma-t", f"{st:.9g}", "--sigma-s", f"{ALBEDO * st:.9g}", "--ms-correction", "on",
            "--channels", "G", "--out", str(out), *extra]
    return subprocess.run(argv, capture_output=True, text=True, timeout=600, env=dict(os.environ))


@pytest.mark.slow  # a real dense extraction in a subprocess: about a minute
def test_cli_shows_the_rounds_on_stderr(capture: Capture, tmp_path: Path) -> None:
    shown = _phasecat_extract(capture, tmp_path / "a.json")
    assert shown.returncode == 0, shown.stderr
    assert "ms correction G" in shown.stderr and "round" in shown.stderr, shown.stderr
    assert "M photons" in shown.stderr, shown.stderr
    assert "ms correction" not in shown.stdout
    hidden = _phasecat_extract(capture, tmp_path / "b.json", "--no-progress")
    assert hidden.returncode == 0, hidden.stderr
    assert "ms correction G" not in hidden.stderr, hidden.stderr
