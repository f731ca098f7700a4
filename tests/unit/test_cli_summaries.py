"""``synth-frame`` and ``calibrate``: a summary for a person on stdout, ``--json`` for scripts, progress
bars on stderr (``--no-progress`` hides them), from the real command line."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

CAMERA = "distortion=-0.03,tilt=2.5,vignetting=cos4"
SYNTH = ["synth-frame", "--phase", "hg:0.5", "--depth-mm", "10", "--sigma-t", "0.03", "--sigma-s", "0.03",
         "--size", "600x400", "--pixel-pitch-mm", "0.08", "--camera", CAMERA, "--screen-response", "1-0.3sin2",
         "--exposures", "1/400,1/25,1/5", "--orders", "all", "--ms-photons", "1e6"]


def _phasecat(*argv: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PHASECAT_")}
    return subprocess.run([sys.executable, "-m", "phasecat.services.cli", *argv], capture_output=True, text=True,
                          timeout=300, env=env, cwd=cwd)


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A chessboard, its geometry calibration, and a bracket of a reference, made by the command line."""
    d = tmp_path_factory.mktemp("rig")
    board = _phasecat("synth-frame", "--chessboard", "11x8", "--square-mm", "3.8", "--size", "600x400",
                      "--pixel-pitch-mm", "0.08", "--camera", CAMERA, "--flat", "--out", "board.dng", cwd=d)
    assert board.returncode == 0, board.stderr
    assert board.stdout.startswith("wrote board.dng: a 11x8 chessboard") and "board_flat.dng" in board.stdout
    return d


def test_synth_frame_summary_bars_and_json(rig: Path) -> None:
    run = _phasecat(*SYNTH, "--out", "ref.dng", cwd=rig)
    assert run.returncode == 0, run.stderr
    truth = json.loads((rig / "ref.json").read_text())
    out = run.stdout
    assert out.startswith("wrote 3 frame(s): ref_e0.dng, ref_e1.dng, ref_e2.dng; truth in ref.json"), out
    assert "exposures 1/400 s, 1/25 s, 1/5 s" in out and "L = 10 mm" in out, out
    for c in "RGB":
        assert f"{c}: truth g = {truth['phase'][c]['g']:.4f} (hg:0.5), σt = 0.03, σs = 0.03 mm⁻¹" in out, out
    for stage in ("single scattering", "multiple scattering", "screen", "exposures"):
        assert f"{stage}: 100%|" in run.stderr, (stage, run.stderr[-2000:])
    assert "1.00M/1.00M" in run.stderr, "the photon bar counts the photons traced"

    quiet = _phasecat(*SYNTH, "--out", "ref.dng", "--json", "--no-progress", cwd=rig)
    assert quiet.returncode == 0 and quiet.stderr == "", quiet.stderr
    summary = json.loads(quiet.stdout)
    assert summary["frames"] == ["ref_e0.dng", "ref_e1.dng", "ref_e2.dng"] and summary["sidecar"] == "ref.json"


def test_calibrate_summaries_bar_and_json(rig: Path) -> None:
    geo = _phasecat("calibrate", "geometry", "board.dng", "--pattern", "11x8", "--square-mm", "3.8", "--rig-id",
                    "rig-a", "--out", "rig.yaml", cwd=rig)
    assert geo.returncode == 0, geo.stderr
    assert geo.stdout.startswith("wrote rig.yaml: rig rig-a, geometry from 88 corners"), geo.stdout
    assert "pitch 0.08" in geo.stdout and "residual rms" in geo.stdout and "distortion k1 = " in geo.stdout
    as_json = _phasecat("calibrate", "geometry", "board.dng", "--pattern", "11x8", "--square-mm", "3.8",
                        "--rig-id", "rig-a", "--out", "rig.yaml", "--json", cwd=rig)
    assert json.loads(as_json.stdout)["corners"] == 88

    if not (rig / "ref_e0.dng").exists():
        assert _phasecat(*SYNTH, "--out", "ref.dng", "--no-progress", cwd=rig).returncode == 0
    screen = ["calibrate", "screen", "ref_e0.dng", "ref_e1.dng", "ref_e2.dng", "--calibration", "rig.yaml",
              "--depth-mm", "10", "--sigma-t", "0.03", "--sigma-s", "0.03", "--phase", "hg:0.5", "--flat",
              "board_flat.dng", "--out", "rig.yaml"]
    sc = _phasecat(*screen, cwd=rig)
    assert sc.returncode == 0, sc.stderr
    lines = sc.stdout.splitlines()
    assert lines[0].startswith("wrote rig.yaml: screen response T(θ) calibrated over "), sc.stdout
    assert "(multiple scattering traced)" in lines[0] and "χ²/dof" in lines[1] and "T(10°) = " in lines[2]
    assert "multiple-scattering traces: 100%|" in sc.stderr and "9/9" in sc.stderr, sc.stderr[-2000:]
    data = json.loads(_phasecat(*screen, "--json", "--no-progress", cwd=rig).stdout)
    assert data["ms_correction"] is True and data["out"] == "rig.yaml"


def test_simulate_and_render_show_their_bars_on_stderr(tmp_path: Path) -> None:
    sim = ["simulate", "--depth-mm", "10", "--sigma-t", "0.5", "--sigma-s", "0.45", "--engine", "mc", "--photons",
           "2e5", "--channels", "G", "--out", "s.json"]
    run = _phasecat(*sim, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "photons:" in run.stderr and "/200k" in run.stderr, run.stderr[-2000:]
    assert run.stdout.startswith("mc: 200,000 photons in ") and "wrote s.json" in run.stdout, run.stdout
    assert "photons:" not in _phasecat(*sim, "--no-progress", cwd=tmp_path).stderr

    ren = ["render", "--phase", "hg:0.9", "--sigma-t", "0.1", "--sigma-s", "0.09", "--size", "32x32", "--samples", "8",
           "--scene", "sphere", "--no-denoise", "--out", "p.png"]
    run = _phasecat(*ren, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "render: 100%|" in run.stderr and "8/8" in run.stderr, run.stderr[-2000:]
    assert run.stdout.startswith("render: sphere 32×32") and "→ p.png" in run.stdout, run.stdout
    assert "%|" not in _phasecat(*ren, "--no-progress", cwd=tmp_path).stderr
