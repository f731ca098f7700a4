"""The commands of the README and of the real-rig guide (docs/rig-guide.md), run as a user runs them: from
the root of a fresh checkout, in order, each checked for its exit status; afterwards the checkout holds
no file git does not know or ignore.  The guide's run also regenerates docs/examples/rig-1.yaml (its
calibrated rig) and validates the example campaign manifest, so both stay what the guide's commands make.

The checkout is a copy of the tracked files of this working tree (uncommitted changes included) made
into a git repository of its own.  The README's blocks that need ``make demo`` or the servers (marked
``setup`` or ``repo``) run in tests/system/test_readme.py; here the ones a user runs on a bare checkout.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from tests.conftest import require

ROOT = Path(__file__).resolve().parents[2]
GUIDE = ROOT / "docs" / "rig-guide.md"
README_BLOCK = re.compile(r"(?:<!-- readme-test: (?P<mode>[a-z]+) -->\s*\n)?```bash\n(?P<body>.*?)```", re.S)
BASH_BLOCK = re.compile(r"```bash\n(?P<body>.*?)```", re.S)

pytestmark = pytest.mark.slow


def readme_blocks() -> list[str]:
    """The README's bash blocks that run on a bare checkout (no mode comment)."""
    text = (ROOT / "README.md").read_text("utf-8")
    return [m.group("body") for m in README_BLOCK.finditer(text) if not m.group("mode")]


def guide_blocks() -> list[str]:
    return [m.group("body") for m in BASH_BLOCK.finditer(GUIDE.read_text("utf-8"))]


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PHASECAT_")}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    return env


def _git(cwd: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=cwd, check=True, text=True, capture_output=True,
                          env={**_env(), "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@localhost",
                               "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@localhost"}).stdout


def _run(script: str, cwd: Path, what: str) -> subprocess.CompletedProcess[str]:
    out = subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=cwd, env=_env(), text=True,
                         capture_output=True, timeout=900)
    assert out.returncode == 0, (f"{what} failed (exit {out.returncode}):\n{script}\n--- stdout\n{out.stdout[-4000:]}"
                                 f"\n--- stderr\n{out.stderr[-4000:]}")
    return out


@pytest.fixture(scope="module")
def checkout(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh repository holding this working tree's tracked files, committed."""
    require(shutil.which("git") is not None, "git is not installed")
    dest = tmp_path_factory.mktemp("checkout") / "phasecat"
    names = _git(ROOT, "ls-files", "-z").split("\0")
    for name in filter(None, names):
        src = ROOT / name
        if src.is_file():  # a tracked file deleted in the working tree stays deleted
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    _git(dest, "init", "-q")
    _git(dest, "add", "-A")
    _git(dest, "commit", "-qm", "checkout")
    assert _git(dest, "status", "--porcelain") == ""
    return dest


def _untracked(checkout: Path) -> list[str]:
    return [ln for ln in _git(checkout, "status", "--porcelain", "--untracked-files=all").splitlines() if ln]


def test_the_docs_have_the_blocks_this_test_runs() -> None:
    assert len(readme_blocks()) >= 2
    guide = guide_blocks()
    assert len(guide) >= 7
    text = "\n".join(guide)
    for command in ("phasecat chessboard", "calibrate geometry", "calibrate bracket", "calibrate screen",
                    "calibrate coefficients", "campaign validate", "docs/examples/campaign.yaml"):
        assert command in text, command


def test_readme_commands_leave_no_untracked_files(checkout: Path) -> None:
    for i, script in enumerate(readme_blocks()):
        _run(script, checkout, f"README block {i}")
    assert (checkout / "work" / "sample-result.json").is_file()
    assert _untracked(checkout) == [], "the README's commands left files git does not ignore"


def _close(a: Any, b: Any, path: str, problems: list[str]) -> None:
    """Structural equality with a tolerance on numbers (the run's floating point, its photon traces)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            problems.append(f"{path}: keys {sorted(set(a) ^ set(b))} differ")
        for k in set(a) & set(b):
            _close(a[k], b[k], f"{path}.{k}", problems)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            problems.append(f"{path}: {len(a)} items against {len(b)}")
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            _close(x, y, f"{path}[{i}]", problems)
    elif isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        # T(θ) and its σ rest on a traced multiple-scattering term; everything else is deterministic
        tol = 2e-3 if ".screen_response." in path + "." else 1e-6
        if not math.isclose(a, b, rel_tol=tol, abs_tol=tol * 1e-2):
            problems.append(f"{path}: {a!r} against {b!r}")
    elif a != b:
        problems.append(f"{path}: {a!r} against {b!r}")


def test_guide_commands_run_and_regenerate_the_example_rig(checkout: Path) -> None:
    out = _run("\n".join(guide_blocks()), checkout, "the guide's commands")
    # what the guide says the bracket command prints is what it printed
    proposed = re.search(r"--exposures (\S+)", out.stdout)
    assert proposed is not None and f"It prints `--exposures {proposed.group(1)}`" in GUIDE.read_text("utf-8"), (
        out.stdout[-3000:])
    assert "campaign.yaml" in out.stdout + out.stderr
    produced = yaml.safe_load((checkout / "work" / "rig-1" / "rig-1.yaml").read_text("utf-8"))
    committed = yaml.safe_load((ROOT / "docs" / "examples" / "rig-1.yaml").read_text("utf-8"))
    problems: list[str] = []
    _close(produced, committed, "rig-1", problems)
    assert not problems, "docs/examples/rig-1.yaml is not what the guide's commands make:\n" + "\n".join(problems[:20])
    # T(0) = 1 by construction (to rounding)
    assert produced["mapping"]["residual_rms_px"] < 0.1 and abs(produced["screen_response"]["values"][0] - 1) < 1e-12
    # the first extraction of the guide carries only the flag the guide names
    result = json.loads((checkout / "work" / "rig-1" / "milk-result.json").read_text("utf-8"))
    assert [f["code"] for f in result["quality_flags"]] == ["screen_response_extrapolated"], result["quality_flags"]
    assert _untracked(checkout) == [], "the guide's commands left files git does not ignore"
