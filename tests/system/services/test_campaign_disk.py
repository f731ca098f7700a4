"""``phasecat campaign run --wait`` on a data disk too small for it: one line, exit 2, and a re-run resumes.

Real processes (the command, its embedded worker) on a real tmpfs, grown in place (``remount,size=``)
between the runs.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from phasecat.services.campaign import CampaignStalled, DiskWatch
from phasecat.testing.servers import pipeline_env
from tests.support.media_data import can_mount, fill, small_disk, write_two_media

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(not can_mount(), reason="needs root to mount a small tmpfs")]


def _run(manifest: Path, env: dict[str, str], timeout: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "phasecat.services.cli", "campaign", "run", str(manifest), "--wait",
                           "--timeout-s", "300"], env=env, capture_output=True, text=True, timeout=timeout)


def test_a_full_data_disk_stops_the_run_in_one_line_and_a_rerun_resumes(tmp_path: Path) -> None:
    manifest = write_two_media(tmp_path / "campaign")
    with small_disk(tmp_path / "disk", "1m") as disk:
        env = pipeline_env(data_dir=disk / "data", extra={"PHASECAT_PUBLISH": "published",
                                                          "PHASECAT_RENDER_PREVIEWS": "false"})
        t0 = time.monotonic()
        full = _run(manifest, env, timeout=240)
        assert full.returncode == 2, (full.returncode, full.stdout, full.stderr)
        assert time.monotonic() - t0 < 120
        lines = full.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in full.stderr, full.stderr
        assert "disk is full" in lines[0] and "run the same command again" in lines[0], lines[0]
        assert str(disk / "data") in lines[0], lines[0]

        subprocess.run(["mount", "-o", "remount,size=64m", str(disk)], check=True)  # the disk is grown
        again = _run(manifest, env, timeout=300)
        assert again.returncode == 0, (again.stdout, again.stderr)
        assert "2 frame set(s): 2 done, 0 failed" in again.stdout, again.stdout


def test_the_wait_fails_within_its_grace_once_the_data_disk_has_no_free_byte(tmp_path: Path) -> None:
    with small_disk(tmp_path / "disk", "1m") as disk:
        watch = DiskWatch(disk, grace_s=0.5)
        watch.check()  # space left: nothing to say
        filler = fill(disk)
        t0 = time.monotonic()
        with pytest.raises(CampaignStalled, match=r"the disk is full \(0 bytes free under .*run the same command"):
            while time.monotonic() - t0 < 5:
                watch.check()
                time.sleep(0.1)
        assert 0.5 <= time.monotonic() - t0 < 2
        filler.unlink()
        watch.check()  # space again: the grace starts over
        assert watch.full_since is None
