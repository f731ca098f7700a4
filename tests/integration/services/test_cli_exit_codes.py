"""The exit statuses of docs/cli.md ("Exit status"), row by row, from the real command line in a subprocess.

0 done (``--help`` of every command, and real runs), 1 the work failed (``devices`` without a usable
device), 2 bad input (an unknown option for every command, and each command's own refusals), 3
``--strict`` on a flagged result, 4 a service that cannot be reached or a database that does not exist
(every command that reads the catalogue or the job tables), 130 Ctrl-C (one line, no traceback).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from phasecat.services.cli import build_parser
from phasecat.services.commands import _exit
from phasecat.services.commands._help import all_parsers
from tests.support.frames import flagged_frame

ROOT = Path(__file__).resolve().parents[3]

#: every command a user can run, down to its action (``phasecat catalogue medium set``)
LEAVES = sorted(name.removeprefix("phasecat ") for name, p in all_parsers(build_parser()).items()
                if name != "phasecat" and not any(a.__class__.__name__ == "_SubParsersAction" for a in p._actions))


def _env(tmp: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PHASECAT_")}
    env.update(PHASECAT_DATA_DIR=str(tmp / "phasecat-data"), **extra)
    return env


def _phasecat(*argv: str, env: dict[str, str], cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "phasecat.services.cli", *argv], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=cwd)


def _one_error_line(proc: subprocess.CompletedProcess[str]) -> str:
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-3000:]
    return lines[0]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_statuses_are_the_documented_ones() -> None:
    table = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    for code in (_exit.OK, _exit.FAILED, _exit.BAD_INPUT, _exit.FLAGGED, _exit.UNAVAILABLE, _exit.INTERRUPTED):
        assert f"\n| {code} |" in table, f"exit status {code} is not in docs/cli.md's table"


# ------------------------------------------------------------------ 0 and 2 for every command


def test_every_command_is_covered() -> None:
    assert {"synth-frame", "extract", "status", "catalogue ls", "catalogue medium set", "campaign run",
            "calibrate screen", "capture-agent watch", "worker", "lineage", "devices"} <= set(LEAVES), LEAVES


@pytest.mark.parametrize("command", LEAVES)
def test_help_is_status_0_and_an_unknown_option_status_2(command: str, tmp_path: Path) -> None:
    env = _env(tmp_path)
    assert _phasecat(*command.split(), "--help", env=env, cwd=tmp_path).returncode == _exit.OK
    bad = _phasecat(*command.split(), "--no-such-option", env=env, cwd=tmp_path)
    assert bad.returncode == _exit.BAD_INPUT, bad.stderr
    assert "usage: phasecat" in bad.stderr and "Traceback" not in bad.stderr, bad.stderr
    assert "--no-such-option" in bad.stderr or " required" in bad.stderr, bad.stderr


# ------------------------------------------------------------------ 2: each command's own refusals


@pytest.fixture(scope="module")
def frame(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small frame of noise and a spot: its extraction carries error-severity flags."""
    return flagged_frame(tmp_path_factory.mktemp("frame"))


EXTRACT = ["--depth-mm", "50", "--pixel-pitch-mm", "0.1", "--no-progress"]
SYNTH = ["synth-frame", "--phase", "hg:0.9", "--depth-mm", "20", "--sigma-t", "0.02", "--sigma-s", "0.018",
         "--size", "64x48"]

#: (name, argv, words the one error line must hold); ``{tmp}`` and ``{frame}`` are filled in
BAD_INPUT = [
    ("extract: not a frame", ["extract", str(ROOT / "README.md"), *EXTRACT, "--out", "{tmp}/r.json"],
     ["README.md", "not a RAW/DNG frame"]),
    ("extract: σs > σt", ["extract", "{frame}", *EXTRACT, "--sigma-t", "0.05", "--sigma-s", "0.5", "--out",
                          "{tmp}/r.json"], ["--sigma-t/--sigma-s", "sigma_s = 0.5", "sigma_t = 0.05"]),
    ("extract: --out a folder", ["extract", "{frame}", *EXTRACT, "--out", "{tmp}"], ["--out", "existing directory"]),
    ("synth-frame: --out a folder", [*SYNTH, "--out", "{tmp}"], ["--out", "{tmp}", "existing directory"]),
    ("synth-frame: --out not NAME.dng", [*SYNTH, "--out", "{tmp}/frames"], ["--out", "{tmp}/frames", "NAME.dng"]),
    ("simulate: σs > σt", ["simulate", "--depth-mm", "1", "--sigma-t", "0.5", "--sigma-s", "0.9"], ["sigma_s[R]"]),
    ("simulate: --out a folder", ["simulate", "--depth-mm", "1", "--sigma-t", "1", "--sigma-s", "0.5", "--out",
                                  "{tmp}"], ["--out", "existing directory"]),
    ("calibrate show: no file", ["calibrate", "show", "{tmp}/nosuch.yaml"], ["nosuch.yaml", "not found"]),
    ("calibrate geometry: --out suffix", ["calibrate", "geometry", "{frame}", "--pattern", "11x8", "--square-mm",
                                          "3.8", "--out", "{tmp}/rig.txt"], ["--out", ".yaml"]),
    ("campaign validate: no manifest", ["campaign", "validate", "{tmp}/nosuch.yaml"], ["nosuch.yaml"]),
    ("render: no extraction file", ["render", "--extraction", "{tmp}/nosuch.json", "--out", "{tmp}/p.png"],
     ["--extraction", "nosuch.json"]),
    ("catalogue publish: no file", ["catalogue", "publish", "{tmp}/nosuch.json"], ["nosuch.json"]),
    ("status: unknown state", ["status", "--state", "bogus"], ["--state", "bogus"]),
    ("requeue: nothing chosen", ["requeue"], ["--campaign", "--transient"]),
    ("capture-agent watch: no folder", ["capture-agent", "watch", "{tmp}/nosuch", "--rig", "r", "--campaign", "c",
                                        "--medium", "m", "--depth-mm", "10", "--pixel-pitch-mm", "0.1"],
     ["nosuch", "not a directory"]),
]


@pytest.mark.parametrize("argv,words", [pytest.param(a, w, id=n) for n, a, w in BAD_INPUT])
def test_bad_input_is_status_2_in_one_line(argv: list[str], words: list[str], frame: Path, tmp_path: Path) -> None:
    fill = {"{tmp}": str(tmp_path), "{frame}": str(frame)}

    def filled(text: str) -> str:
        for k, v in fill.items():
            text = text.replace(k, v)
        return text

    proc = _phasecat(*map(filled, argv), env=_env(tmp_path), cwd=tmp_path)
    assert proc.returncode == _exit.BAD_INPUT, (proc.returncode, proc.stderr[-3000:])
    line = _one_error_line(proc)
    assert line.startswith("phasecat ") and ": error: " in line, line
    for w in words:
        assert filled(w) in line, (w, line)
    assert "validation error" not in line and "pydantic" not in line, line


# ------------------------------------------------------------------ 3: --strict


def test_strict_on_a_flagged_result_is_status_3(frame: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    proc = _phasecat("extract", str(frame), *EXTRACT, "--out", str(out), "--strict", env=_env(tmp_path), cwd=tmp_path)
    assert proc.returncode == _exit.FLAGGED, proc.stderr[-3000:]
    assert "--strict" in proc.stderr and out.is_file(), "the flagged result is still written"
    plain = _phasecat("extract", str(frame), *EXTRACT, "--out", str(out), env=_env(tmp_path), cwd=tmp_path)
    assert plain.returncode == _exit.OK, plain.stderr[-3000:]


# ------------------------------------------------------------------ 4: a service that is not there

#: the commands that read the job tables or the catalogue (the manifest is written by the test)
NEEDS_DATABASE = [
    ["status"], ["lineage", "milk", "--channel", "G"], ["reextract", "--all", "--dry-run"],
    ["requeue", "--transient"], ["campaign", "status", "{manifest}"], ["catalogue", "ls"],
    ["catalogue", "get", "milk", "-c", "G"], ["catalogue", "history", "milk", "-c", "G"],
    ["catalogue", "diff", "milk", "-c", "G", "1"], ["catalogue", "export", "milk", "-c", "G"],
    ["render", "--medium", "milk", "--out", "{tmp}/p.png"],
]

MANIFEST = """campaign: c1
channels: [G]
media:
  - {slug: milk, name: Milk, coefficients: {sigma_t: [0.02], sigma_s: [0.018]}}
rigs:
  - {id: rig-a, calibration: {depth_mm: 20, pixel_pitch_mm: 0.2}}
captures:
  - {medium: milk, rig: rig-a, frames: "frames/*.dng"}
"""


def _filled(argv: list[str], tmp: Path) -> list[str]:
    manifest = tmp / "campaign.yaml"
    manifest.write_text(MANIFEST, encoding="utf-8")
    (tmp / "frames").mkdir(exist_ok=True)
    (tmp / "frames" / "a.dng").write_bytes(b"not read by these commands")
    return [a.replace("{tmp}", str(tmp)).replace("{manifest}", str(manifest)) for a in argv]


@pytest.mark.parametrize("argv", NEEDS_DATABASE, ids=lambda a: " ".join(a[:2]))
def test_a_database_that_cannot_be_reached_is_status_4(argv: list[str], tmp_path: Path) -> None:
    port = _free_port()  # nothing listens there
    env = _env(tmp_path, PHASECAT_DATABASE_URL=f"postgresql+psycopg://pc:s3cret@127.0.0.1:{port}/pc")
    proc = _phasecat(*_filled(argv, tmp_path), env=env, cwd=tmp_path)
    assert proc.returncode == _exit.UNAVAILABLE, (proc.returncode, proc.stderr[-3000:])
    line = _one_error_line(proc)
    assert f"127.0.0.1:{port}" in line and "PHASECAT_DATABASE_URL" in line and "s3cret" not in line, line


@pytest.mark.parametrize("argv", [["status"], ["status", "--json"], ["catalogue", "ls"],
                                  ["lineage", "milk", "--channel", "G"],
                                  ["render", "--medium", "milk", "--out", "{tmp}/p.png"]],
                         ids=lambda a: " ".join(a[:2]))
def test_a_database_that_does_not_exist_is_status_4_and_is_not_created(argv: list[str], tmp_path: Path) -> None:
    proc = _phasecat(*_filled(argv, tmp_path), env=_env(tmp_path), cwd=tmp_path)
    assert proc.returncode == _exit.UNAVAILABLE, (proc.returncode, proc.stderr[-3000:])
    line = _one_error_line(proc)
    assert "database" in line and str(tmp_path / "phasecat-data") in line, line
    assert proc.stdout == "" and list(tmp_path.rglob("*.sqlite")) == []


def test_a_catalogue_server_that_cannot_be_reached_is_status_4(tmp_path: Path) -> None:
    url = f"http://127.0.0.1:{_free_port()}"
    for argv in (["catalogue", "ls", "--url", url], ["lineage", "milk", "--channel", "G", "--url", url]):
        proc = _phasecat(*argv, env=_env(tmp_path), cwd=tmp_path)
        assert proc.returncode == _exit.UNAVAILABLE, (argv, proc.stderr[-3000:])
        assert url in _one_error_line(proc)


# ------------------------------------------------------------------ 1: the work failed


def test_devices_without_a_usable_device_is_status_1(tmp_path: Path) -> None:
    proc = _phasecat("devices", env=_env(tmp_path, PHASECAT_OPENCL_DEVICE="9:9"), cwd=tmp_path)
    assert proc.returncode == _exit.FAILED, proc.stderr[-3000:]
    assert "no device chosen" in proc.stdout


# ------------------------------------------------------------------ 130: Ctrl-C


@pytest.fixture(scope="module")
def bracket(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """A two-exposure synthetic capture whose extraction runs the multiple-scattering correction."""
    d = tmp_path_factory.mktemp("bracket")
    made = _phasecat("synth-frame", "--phase", "hg:0.9", "--depth-mm", "50", "--sigma-t", "0.02", "--sigma-s", "0.018",
                     "--size", "400x300", "--exposures", "1/100,1/25", "--no-progress", "--out", str(d / "b.dng"),
                     env=_env(d), cwd=d)
    assert made.returncode == 0, made.stderr
    return [d / "b_e0.dng", d / "b_e1.dng"]


def _interrupted(argv: list[str], tmp: Path, *, after: str, env: dict[str, str] | None = None) -> tuple[int, str]:
    """Start ``argv``, send SIGINT once ``after`` shows on stderr; the exit status and all of stderr."""
    proc = subprocess.Popen([sys.executable, "-m", "phasecat.services.cli", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env or _env(tmp), cwd=tmp)
    assert proc.stderr is not None
    seen = b""
    deadline = time.monotonic() + 240
    while after.encode() not in seen:
        chunk = os.read(proc.stderr.fileno(), 4096)
        assert chunk and time.monotonic() < deadline, f"never showed {after!r}: {seen[-2000:]!r}"
        seen += chunk
    proc.send_signal(signal.SIGINT)
    _, rest = proc.communicate(timeout=120)
    return proc.returncode, (seen + rest).decode()


@pytest.mark.parametrize("argv,after", [
    pytest.param([*SYNTH[:-2], "--size", "100x80", "--orders", "all", "--ms-photons", "1e11", "--out", "{tmp}/i.dng"],
                 "multiple scattering", id="synth-frame"),
    pytest.param(["simulate", "--depth-mm", "20", "--sigma-t", "0.5", "--sigma-s", "0.45", "--engine", "mc",
                  "--backend", "numpy", "--photons", "1e7", "--out", "{tmp}/s.json"], "photons",
                 id="simulate"),
    pytest.param(["extract", *EXTRACT[:4], "--ms-correction", "on", "--sigma-t", "0.02", "--sigma-s", "0.018",
                  "--out", "{tmp}/r.json"], "ms correction", id="extract"),
])
def test_ctrl_c_is_status_130_in_one_line(argv: list[str], after: str, tmp_path: Path, bracket: list[Path]) -> None:
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    if argv[0] == "extract":
        argv[1:1] = [str(p) for p in bracket]
    code, err = _interrupted(argv, tmp_path, after=after)
    assert code == _exit.INTERRUPTED, err[-3000:]
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-3000:]
    last = err.strip().splitlines()[-1]
    assert last == f"phasecat {argv[0]}: interrupted", err[-3000:]
    assert not [p for p in tmp_path.iterdir() if p.suffix in (".dng", ".json")], "nothing half-written is left"


def test_capture_agent_says_what_it_watches_and_what_is_left(frame: Path, tmp_path: Path) -> None:
    """Embedded mode: the agent uploads and queues the frame, then says its outbox is empty (``--json``: the
    numbers)."""
    watch = tmp_path / "w"
    watch.mkdir()
    (watch / "f.dng").write_bytes(frame.read_bytes())
    common = ["--rig", "rig-a", "--campaign", "c", "--medium", "m", "--depth-mm", "50", "--pixel-pitch-mm", "0.1",
              "--timeout-s", "120"]
    run = _phasecat("capture-agent", "watch", str(watch), *common, "--drain", "--settle-s", "0.2", env=_env(tmp_path),
                    cwd=tmp_path)
    assert run.returncode == _exit.OK, run.stderr[-3000:]
    assert f"watching {watch} for rig rig-a (campaign c, medium m) until its outbox is empty" in run.stderr
    assert run.stdout.strip() == "outbox empty: every frame is uploaded and every set published", run.stdout
    up = _phasecat("capture-agent", "upload", str(watch / "f.dng"), *common, "--json", env=_env(tmp_path),
                   cwd=tmp_path)
    assert up.returncode == _exit.OK, up.stderr[-3000:]
    assert json.loads(up.stdout) == {"outbox": {"frames_pending_upload": 0, "sets_open": 0, "sets_pending_publish": 0}}
