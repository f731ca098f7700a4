"""Every ```python block of README.md runs as written (in a fresh folder), as the bash blocks do in
tests/system/test_readme.py."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BLOCK = re.compile(r"```python\n(?P<body>.*?)```", re.S)
BLOCKS = [m.group("body") for m in BLOCK.finditer((ROOT / "README.md").read_text(encoding="utf-8"))]


def test_the_readme_has_python_blocks() -> None:
    assert BLOCKS


@pytest.mark.parametrize("body", BLOCKS, ids=[f"block{i}" for i in range(len(BLOCKS))])
def test_readme_python_block_runs(body: str, tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PHASECAT_")}
    env["MPLBACKEND"] = "Agg"
    out = subprocess.run([sys.executable, "-c", body], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    made = {p.name for p in tmp_path.iterdir()}
    for name in re.findall(r'"([\w.-]+\.(?:png|csv))"', body):
        assert name in made, (name, sorted(made))
