"""``phasecat campaign report --out`` checks its output folder before it publishes anything.

A campaign through the embedded pipeline (three rigs, one set each); then ``report --out`` naming an
existing file, and a folder on a disk remounted read-only (root: a real tmpfs), must each be refused in
one line, exit 2, with no combined version published; the same report into a writable folder then
publishes the combination (one new version) and writes the report.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from phasecat.services.catalogue.factory import local_catalogue
from phasecat.testing.servers import pipeline_env, settings_for
from tests.support.campaign_data import write_campaign
from tests.support.media_data import can_mount, small_disk

pytestmark = pytest.mark.integration


def _cli(env: dict[str, str], *argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "phasecat.services.cli", *argv], env=env, capture_output=True,
                          text=True, timeout=600)


def _versions(url: str) -> list[int]:
    service = local_catalogue(url)
    try:
        return sorted(v.version for v in service.history("hg-test", "G"))
    finally:
        service.close()


def test_report_out_is_checked_before_anything_is_published(tmp_path: Path) -> None:
    env = pipeline_env(data_dir=tmp_path / "data", extra={"PHASECAT_PUBLISH": "published",
                                                          "PHASECAT_RENDER_PREVIEWS": "false"})
    url = settings_for(env).database.url
    manifest = write_campaign(tmp_path / "campaign", campaign="rep")
    run = _cli(env, "campaign", "run", str(manifest), "--wait", "--timeout-s", "600")
    assert run.returncode == 0, run.stderr[-3000:]
    before = _versions(url)
    assert before == [1, 2, 3], before

    existing = tmp_path / "report.html"
    existing.write_text("a file someone keeps\n")
    refused = [_cli(env, "campaign", "report", str(manifest), "--out", str(existing))]
    if can_mount():
        with small_disk(tmp_path / "ro", "4m") as disk:
            subprocess.run(["mount", "-o", "remount,ro", str(disk)], check=True, capture_output=True)
            refused.append(_cli(env, "campaign", "report", str(manifest), "--out", str(disk / "report")))
    for r in refused:
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
        assert "--out" in lines[0], lines
    assert "is an existing file; give a folder" in refused[0].stderr
    if len(refused) > 1:
        assert "read-only" in refused[1].stderr.lower() and "--out" in refused[1].stderr, refused[1].stderr
    assert existing.read_text() == "a file someone keeps\n"
    assert _versions(url) == before  # nothing combined, nothing published

    ok = _cli(env, "campaign", "report", str(manifest), "--out", str(tmp_path / "out"))
    assert ok.returncode == 0, ok.stderr[-3000:]
    assert (tmp_path / "out" / "index.html").is_file() and (tmp_path / "out" / "report.json").is_file()
    assert _versions(url) == [1, 2, 3, 4]
