"""A data folder on a read-only disk: every command says so in one line naming the folder, exit 2.

Real processes on a real tmpfs remounted read-only (root: ``mount -o remount,ro``): ``campaign run`` and
``reextract`` (their worker's log cannot be opened), ``status``, ``lineage`` and ``catalogue ls`` (the
SQLite database cannot be opened for writing) — never a traceback, never "start PostgreSQL".
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from phasecat.testing.servers import pipeline_env
from tests.support.media_data import can_mount, small_disk, write_two_media

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(not can_mount(), reason="needs root to mount a tmpfs read-only")]


def _phasecat(*argv: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "phasecat.services.cli", *argv], env=env, capture_output=True,
                          text=True, timeout=120)


def test_every_command_names_the_read_only_data_folder(tmp_path: Path) -> None:
    manifest = write_two_media(tmp_path / "campaign")
    with small_disk(tmp_path / "disk", "64m") as disk:
        data = disk / "data"
        env = pipeline_env(data_dir=data)
        made = _phasecat("reextract", "--all", "--dry-run", env=env)  # the folder, its database and tables
        assert made.returncode == 0, made.stderr
        assert _phasecat("catalogue", "ls", env=env).returncode == 0
        (data / "logs").mkdir(exist_ok=True)  # as a run leaves it: the worker's log is what cannot be opened
        subprocess.run(["mount", "-o", "remount,ro", str(disk)], check=True, capture_output=True)
        for argv in (("campaign", "run", str(manifest), "--wait", "--timeout-s", "60"),
                     ("reextract", "--all", "--wait", "--timeout-s", "60"),
                     ("status",), ("lineage", "milk", "--channel", "G"), ("catalogue", "ls")):
            r = _phasecat(*argv, env=env)
            lines = r.stderr.strip().splitlines()
            assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, (argv, r.stderr)
            assert f"the folder {data} is read-only" in lines[0], (argv, lines[0])
            assert "PostgreSQL" not in lines[0], (argv, lines[0])
