"""Every command block of README.md runs as written, so that the README cannot drift from the tool.

Each ```bash block is run by bash (``set -euo pipefail``) with the virtual environment's ``bin`` first on
PATH.  An HTML comment just above a block says where it runs (rendered READMEs do not show it):

* ``<!-- readme-test: setup -->`` — the set-up block: ``make demo`` runs for real in the repository (the
  later blocks use its ``demo-output/``); ``make test`` is this suite itself, so the test checks what
  it would run instead of recursing into it;
* ``<!-- readme-test: repo -->`` — in the repository root, after the demo (the catalogue of the demo,
  the process topology of ``make up``);
* no comment — in a fresh temporary directory.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import require

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
BLOCK = re.compile(r"(?:<!-- readme-test: (?P<mode>[a-z]+) -->\s*\n)?```bash\n(?P<body>.*?)```", re.S)


def blocks() -> list[tuple[str, str]]:
    """(mode, script) of every bash block, in README order."""
    return [(m.group("mode") or "tmp", m.group("body")) for m in BLOCK.finditer(README.read_text("utf-8"))]


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PHASECAT_")}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    return env


def _run(script: str, cwd: Path, *, timeout: float) -> subprocess.CompletedProcess[str]:
    out = subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=cwd, env=_env(), text=True,
                         capture_output=True, timeout=timeout)
    assert out.returncode == 0, (
        f"README block failed (exit {out.returncode}) in {cwd}:\n{script}\n--- stdout\n{out.stdout[-4000:]}"
        f"\n--- stderr\n{out.stderr[-4000:]}")
    return out


def test_the_readme_has_the_blocks_this_test_knows() -> None:
    modes = [mode for mode, _ in blocks()]
    assert modes[0] == "setup" and modes.count("setup") == 1, modes
    assert set(modes) <= {"setup", "repo", "tmp"}, modes
    setup = blocks()[0][1]
    assert [ln.split("#")[0].strip() for ln in setup.splitlines() if ln.strip()] == ["make demo", "make test"]


@pytest.mark.slow
@pytest.mark.integration
# the demo alone takes minutes on a 2-CPU machine: the suite-wide 600 s limit is for single tests
@pytest.mark.timeout(3600)
def test_every_readme_block_runs(tmp_path: Path) -> None:
    """The set-up block (``make demo`` for real), then every other block in order."""
    require(shutil.which("make") is not None, "make is not installed")
    # `make test` is this very suite: check what it runs instead of recursing into it
    dry = subprocess.run(["make", "-n", "test"], cwd=ROOT, env=_env(), text=True, capture_output=True,
                         check=True).stdout
    assert "-m pytest" in dry, dry
    shutil.rmtree(ROOT / "demo-output", ignore_errors=True)
    before = _untracked()
    demo = _run("make demo", ROOT, timeout=1500)
    assert (ROOT / "demo-output" / "campaign-report" / "index.html").exists(), demo.stdout[-2000:]
    for i, (mode, script) in enumerate(blocks()[1:], start=1):
        cwd = ROOT if mode == "repo" else tmp_path / f"block{i}"
        cwd.mkdir(exist_ok=True)
        _run(script, cwd, timeout=1200)
    # what the commands write goes to folders git ignores (demo-output/, .stack/, work/)
    assert sorted(set(_untracked()) - set(before)) == [], "the README's commands left files git does not ignore"


def _untracked() -> list[str]:
    """``git status --porcelain`` of the checkout, untracked files listed one by one."""
    return subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], cwd=ROOT, text=True,
                          capture_output=True, check=True).stdout.splitlines()
