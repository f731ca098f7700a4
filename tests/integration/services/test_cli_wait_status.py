"""The status line of a wait: ``campaign run --wait`` and ``reextract --wait`` in embedded mode, their
stderr read as a log (a pipe), and :class:`WaitStatus` on a terminal, fed real job-table rows."""

from __future__ import annotations

import io
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from phasecat.services.commands._progress import WaitStatus, rig_counts
from phasecat.services.jobs import JobStore, State
from tests.support.campaign_data import RIGS, write_campaign


def _env(data: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PHASECAT_") and k != "PROMETHEUS_MULTIPROC_DIR"}
    env.update(PHASECAT_DATA_DIR=str(data), PHASECAT_PUBLISH="draft", PHASECAT_RENDER_PREVIEWS="off")
    return env


def _phasecat(*argv: str, env: dict[str, str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "phasecat.services.cli", *argv], capture_output=True, text=True,
                          timeout=600, env=env, cwd=cwd)


def test_campaign_run_and_reextract_show_the_sets_per_rig_while_they_wait(tmp_path: Path) -> None:
    manifest = write_campaign(tmp_path)
    env = _env(tmp_path / "data")
    run = _phasecat("campaign", "run", str(manifest), "--wait", env=env, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    lines = [ln for ln in run.stderr.splitlines() if ln.startswith("campaign run: ")]
    live = [ln for ln in lines if re.match(r"campaign run: \d+ s — ", ln)]
    assert live, run.stderr[-3000:]
    for rig in RIGS:  # every rig, with its four counts
        assert re.search(rf"{rig} \d+ done, \d+ failed, \d+ running, \d+ waiting", live[0]), live[0]
    assert len(set(live)) == len(live), "a log gets a line only when the counts change"
    summary = lines[-1]
    assert summary.startswith("campaign run: 3 done, 0 failed of 3 frame set(s) in "), summary
    assert all(f"{rig} 1 done, 0 failed, 0 running, 0 waiting" in summary for rig in RIGS), summary
    assert "3 done, 0 failed" in run.stdout  # the result itself stays on stdout

    table = _phasecat("status", env=env, cwd=tmp_path).stdout.splitlines()
    assert table[1].split()[:3] == ["FRAME", "SET", "RIG"], table
    assert sorted(ln.split()[1] for ln in table[2:]) == list(RIGS), table

    quiet = _phasecat("reextract", "--all", "--method", "exact", "--dry-run", "--json", env=env, cwd=tmp_path)
    assert quiet.returncode == 0 and "reextract: " not in quiet.stderr, "a dry run waits for nothing"
    planned = json.loads(quiet.stdout)
    assert (planned["dry_run"], planned["submitted"], planned["would_submit"]) == (True, 0, 3), planned
    text = _phasecat("reextract", "--all", "--method", "exact", "--dry-run", env=env, cwd=tmp_path).stdout
    assert text.startswith("3 item(s): 3 would submit") and "  would submit " in text, text
    rx = _phasecat("reextract", "--all", "--method", "exact", "--wait", "--json", env=env, cwd=tmp_path)
    assert rx.returncode == 0, rx.stderr[-3000:]
    status = [ln for ln in rx.stderr.splitlines() if ln.startswith("reextract: ")]
    assert status and status[-1].startswith("reextract: 3 done, 0 failed of 3 frame set(s) in "), rx.stderr[-3000:]
    assert rx.stdout.lstrip().startswith("{"), "--json keeps stdout for the JSON"

    again = _phasecat("reextract", "--all", "--method", "exact", "--wait", "--no-progress", env=env, cwd=tmp_path)
    assert again.returncode == 0 and "reextract: " not in again.stderr, again.stderr[-3000:]


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture
def jobs(tmp_path: Path) -> JobStore:
    store = JobStore(f"sqlite:///{tmp_path / 'jobs.sqlite'}")
    for i, rig in enumerate(("rig-a", "rig-a", "rig-b")):
        store.ensure_set(f"s{i}", campaign="c", medium="m", rig_id=rig)
    return store


def test_the_terminal_line_is_rewritten_in_place_and_ends_with_a_summary(jobs: JobStore) -> None:
    term = _Terminal()
    status = WaitStatus("requeue", stream=term, interval_s=0.0)
    status([jobs.get(f"s{i}") for i in range(3)])
    jobs.advance("s0", State.QUEUED)
    jobs.advance("s0", State.EXTRACTING)
    jobs.advance("s2", State.QUEUED)
    jobs.fail("s2", "corrupt RAW")
    sets = [jobs.get(f"s{i}") for i in range(3)]
    assert rig_counts(sets) == {"rig-a": {"done": 0, "failed": 0, "running": 1, "waiting": 1},
                                "rig-b": {"done": 0, "failed": 1, "running": 0, "waiting": 0}}
    status(sets)
    status.close()
    text = term.getvalue()
    assert text.count("\r") >= 3 and "\x1b[K" in text, repr(text)
    assert "rig-a 0 done, 0 failed, 1 running, 1 waiting; rig-b 0 done, 1 failed" in text, repr(text)
    last = text.split("\r")[-1]
    assert last.endswith("\n") and last.count("\n") == 1, repr(last)
    assert "requeue: 0 done, 1 failed, 2 unfinished of 3 frame set(s)" in last, repr(last)


def test_a_disabled_status_writes_nothing(jobs: JobStore) -> None:
    term = _Terminal()
    status = WaitStatus("campaign run", stream=term, enabled=False, interval_s=0.0)
    status([jobs.get("s0")])
    status.close()
    assert term.getvalue() == ""


def _noise_campaign(root: Path) -> Path:
    """One capture of a frame of noise and a spot: its extraction is done, with error-severity flags."""
    import numpy as np

    from phasecat.pipelines.rawio import write_dng

    (root / "frames").mkdir(parents=True)
    img = 512 + np.random.default_rng(0).normal(0, 2, (60, 80))
    img[28:32, 38:42] += 5000
    write_dng(root / "frames" / "noise.dng", np.clip(np.rint(img), 0, 16383).astype(np.uint16), black_level=512,
              white_level=16383, exposure_time_s=0.01)
    (root / "frames" / "noise.json").write_text(json.dumps(
        {"frames": [{"file": "noise.dng", "exposure_time_s": 0.01, "role": "signal"}], "darks": []}))
    manifest = root / "campaign.yaml"
    manifest.write_text("campaign: flagged\nchannels: [G]\nmedia:\n"
                        "  - {slug: noise, name: Noise, coefficients: {sigma_t: [0.02], sigma_s: [0.018]}}\n"
                        "rigs:\n  - {id: rig-a, calibration: {depth_mm: 50, pixel_pitch_mm: 0.1}}\n"
                        "captures:\n  - {medium: noise, rig: rig-a, frames: \"frames/*.dng\"}\n", encoding="utf-8")
    return manifest


def test_strict_flags_a_flagged_run_and_ctrl_c_ends_a_wait_in_one_line(tmp_path: Path) -> None:
    manifest = _noise_campaign(tmp_path)
    env = _env(tmp_path / "data")
    plain = ["campaign", "run", str(manifest), "--wait"]
    assert _phasecat(*plain, "--strict", "--no-progress", env=env, cwd=tmp_path).returncode == 3
    strict = _phasecat(*plain, "--strict", env=env, cwd=tmp_path)  # run again: nothing new, the same flags
    assert strict.returncode == 3, strict.stderr[-3000:]
    line = strict.stderr.strip().splitlines()[-1]
    assert line.startswith("phasecat campaign run: --strict: 1 frame set(s) with error-severity quality flags: "), line
    assert _phasecat(*plain, env=env, cwd=tmp_path).returncode == 0, "without --strict a flagged result is done"
    assert _phasecat("campaign", "run", str(manifest), "--strict", env=env, cwd=tmp_path).returncode == 2

    rx = _phasecat("reextract", "--all", "--method", "paper", "--wait", "--strict", env=env, cwd=tmp_path)
    assert rx.returncode == 3 and "phasecat reextract: --strict: 1 frame set(s)" in rx.stderr, rx.stderr[-3000:]

    proc = subprocess.Popen([sys.executable, "-m", "phasecat.services.cli", "reextract", "--all", "--method", "exact",
                             "--wait"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=tmp_path)
    assert proc.stderr is not None
    seen = b""
    while b"reextract: " not in seen:  # the wait has begun
        chunk = os.read(proc.stderr.fileno(), 4096)
        assert chunk, seen[-2000:]
        seen += chunk
    proc.send_signal(signal.SIGINT)
    _, rest = proc.communicate(timeout=120)
    err = (seen + rest).decode()
    assert proc.returncode == 130 and "Traceback" not in err, err[-3000:]
    lines = err.strip().splitlines()
    assert lines[-1] == "phasecat reextract: interrupted", err[-3000:]
    assert lines[-2].startswith("reextract: ") and " of 1 frame set(s) in " in lines[-2], err[-3000:]

    late = _phasecat("reextract", "--all", "--ms-correction", "off", "--wait", "--no-worker", "--timeout-s", "1",
                     env=env, cwd=tmp_path)  # nobody works on it: the wait gives up
    assert late.returncode == 1, late.stderr[-3000:]
    last = late.stderr.strip().splitlines()[-1]
    assert last.startswith("phasecat reextract: error: re-extraction: 1 frame set(s) unfinished after 1 s"), last
    assert "Traceback" not in late.stderr
