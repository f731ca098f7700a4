"""CLI commands check their output destinations first: an existing directory, a read-only location or a
parent that is a file fails at once in one line (exit 2), before any computation, with no traceback."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from phasecat.services.cli import main
from tests.support.frames import flagged_frame


@pytest.fixture(scope="module")
def frame(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return flagged_frame(tmp_path_factory.mktemp("frame"))


def _commands(frame: Path, out: str, plot: str | None = None) -> dict[str, list[str]]:
    ex = ["extract", str(frame), "--depth-mm", "50", "--pixel-pitch-mm", "0.1", "--out", out]
    if plot is not None:
        ex = ["extract", str(frame), "--depth-mm", "50", "--pixel-pitch-mm", "0.1", "--out", out + ".json",
              "--plot", plot]
    return {
        "extract": ex,
        "simulate": ["simulate", "--depth-mm", "1", "--sigma-t", "1", "--sigma-s", "0.9", "--phase", "hg:0.5",
                     "--photons", "1e3", "--out", out],
        "synth-frame": ["synth-frame", "--phase", "hg:0.9", "--depth-mm", "50", "--sigma-t", "0.01",
                        "--sigma-s", "0.009", "--size", "64x48", "--out", out + ".dng"],
    }


@pytest.mark.parametrize("cmd", ["extract", "simulate"])
def test_out_is_existing_directory(cmd: str, frame: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "adir"
    d.mkdir()
    assert main(_commands(frame, str(d))[cmd]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "existing directory" in err and "Traceback" not in err, err


def test_plot_is_existing_directory(frame: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "pdir"
    d.mkdir()
    assert main(_commands(frame, str(tmp_path / "r"), plot=str(d))["extract"]) == 2
    err = capsys.readouterr().err
    assert "--plot" in err and "existing directory" in err, err
    assert not (tmp_path / "r.json").exists(), "no result may be written when the plot cannot be"


@pytest.mark.parametrize("cmd", ["extract", "simulate", "synth-frame"])
def test_parent_is_a_file(cmd: str, frame: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "plain"
    f.write_text("x")
    assert main(_commands(frame, str(f / "sub" / "out"))[cmd]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "not a directory" in err, err


@pytest.mark.parametrize("cmd", ["extract", "simulate", "synth-frame"])
def test_read_only_destination(cmd: str, frame: Path, tmp_path: Path) -> None:
    """A read-only filesystem (a read-only bind mount in a private mount namespace when the tests run
    as root, where permissions would not apply; a mode-555 directory otherwise): one line on stderr,
    exit 2, and nothing written."""
    ro = tmp_path / "ro"
    ro.mkdir()
    argv = [sys.executable, "-m", "phasecat.services.cli", *_commands(frame, str(ro / "out"))[cmd]]
    if os.geteuid() == 0:
        unshare = shutil.which("unshare")
        assert unshare, "unshare (util-linux) is needed for a read-only mount"
        script = 'mount --bind "$0" "$0" && mount -o remount,bind,ro "$0" "$0" && exec "$@"'
        argv = [unshare, "-m", "sh", "-c", script, str(ro), *argv]
    else:
        ro.chmod(0o555)
    try:
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and "cannot be written" in lines[0] and "--out" in lines[0], proc.stderr[-2000:]
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o755)
