"""The command line as a user meets it: unreachable services, output files, summaries, help."""

from __future__ import annotations

import json
import math
import os
import re
import socket
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from phasecat.pipelines.rawio import write_dng
from phasecat.schemas import ExtractionResult
from phasecat.services.cli import main
from phasecat.services.commands._help import all_parsers, options_without_help


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _phasecat(*argv: str, env: dict[str, str] | None = None, cwd: str | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "phasecat.services.cli", *argv], capture_output=True, text=True,
                          timeout=300, env=env if env is not None else dict(os.environ), cwd=cwd)


def test_status_with_the_database_down_is_one_line() -> None:
    port = _free_port()  # nothing listens there
    env = dict(os.environ, PHASECAT_DATABASE_URL=f"postgresql+psycopg://phasecat:s3cret-pass@127.0.0.1:{port}/pc")
    proc = _phasecat("status", env=env)
    assert proc.returncode == 4, proc.stderr  # a service that cannot be reached
    err = proc.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert f"127.0.0.1:{port}" in err and "PostgreSQL" in err and "PHASECAT_DATABASE_URL" in err
    assert "s3cret-pass" not in err


# ------------------------------------------------------------------ extract and simulate output


@pytest.fixture(scope="module")
def frame(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny single-exposure frame of noise and a spot: extraction runs in about a second and must
    come back with error-severity flags (no scattering signal worth the name)."""
    d = tmp_path_factory.mktemp("frame")
    img = 512 + np.random.default_rng(0).normal(0, 2, (60, 80))
    img[28:32, 38:42] += 5000
    return write_dng(d / "f.dng", np.clip(np.rint(img), 0, 16383).astype(np.uint16), black_level=512,
                     white_level=16383, exposure_time_s=0.01)


def _extract(frame: Path, out: Path, *extra: str) -> list[str]:
    return ["extract", str(frame), "--depth-mm", "50", "--pixel-pitch-mm", "0.1", "--out", str(out),
            "--no-progress", *extra]


def test_extract_prints_a_human_summary_and_strict_fails_on_error_flags(
    frame: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "r.json"
    assert main(_extract(frame, out)) == 0
    cap = capsys.readouterr()
    result = ExtractionResult.model_validate_json(out.read_text())
    errors = [f for f in result.quality_flags if f.severity == "error"]
    assert errors, "the fixture must produce error-severity flags"
    assert cap.out.strip().startswith(f"wrote {out}") and "{" not in cap.out
    diags = {d.channel: d for d in result.diagnostics}
    for t in result.channels:
        d = diags[t.channel]
        line = next(ln for ln in cap.err.splitlines() if ln.strip().startswith(f"{t.channel.value}:"))
        assert f"measured {math.degrees(d.theta_min):.1f}°–{math.degrees(d.theta_max):.1f}°" in line, line
        assert f"g = {t.g:.3f} ± {d.g_std:.3f}" in line, line
        assert "normalisation" in line
    for f in result.quality_flags:  # every flag, with its severity and message
        where = f"[{f.channel.value}]" if f.channel else ""
        assert f"{f.severity.upper():<7} {f.code}{where}: {f.message}" in cap.err
    assert "calibration says 0 mm" not in cap.err

    assert main(_extract(frame, out, "--strict")) == 3
    assert "--strict" in capsys.readouterr().err
    assert out.is_file()

    assert main(_extract(frame, out, "--json")) == 0
    cap = capsys.readouterr()
    summary = json.loads(cap.out)
    assert set(summary["channels"]) == {"R", "G", "B"} and summary["out"] == str(out)
    assert "quality flags" in cap.err


def test_simulate_prints_text_by_default_and_json_on_request(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ["simulate", "--depth-mm", "1", "--sigma-t", "1", "--sigma-s", "0.9", "--phase", "hg:0.5",
            "--engine", "analytic", "--channels", "G", "--no-progress"]
    out = tmp_path / "s.json"
    assert main([*base, "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "Rd" in cap.out and f"wrote {out}" in cap.out and "{" not in cap.out
    assert json.loads(out.read_text())["kind"] == "simulation_result"
    assert main([*base, "--out", str(out), "--json"]) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out)["kind"] == "simulation_result" and "Rd" in cap.err


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o077])
def test_output_files_respect_the_umask(mask: int, frame: Path, tmp_path: Path) -> None:
    old = os.umask(mask)
    try:
        out, plot, sim = tmp_path / "r.json", tmp_path / "r.png", tmp_path / "s.json"
        assert main([*_extract(frame, out), "--plot", str(plot)]) == 0
        assert main(["simulate", "--depth-mm", "1", "--sigma-t", "1", "--sigma-s", "0.9", "--engine", "analytic",
                     "--channels", "G", "--no-progress", "--out", str(sim)]) == 0
    finally:
        os.umask(old)
    for path in (out, plot, sim):
        assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask, (path.name, oct(path.stat().st_mode))


# ------------------------------------------------------------------ --help


def _help_texts(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    monkeypatch.setenv("COLUMNS", "100")  # argparse wraps to the terminal width
    from phasecat.services.cli import build_parser

    return {name: p.format_help() for name, p in all_parsers(build_parser()).items()}


def _option_blocks(text: str) -> list[str]:
    """Each option's entry in a help text (its first line and the indented lines that continue it)."""
    blocks: list[str] = []
    for line in text.splitlines():
        if re.match(r"^  \S", line):
            blocks.append(line.strip())
        elif re.match(r"^\s{4,}\S", line) and blocks:
            blocks[-1] += " " + line.strip()
        elif not line.strip():
            blocks.append("")
    return [b for b in blocks if b]


def test_help_of_every_command_reads_as_a_user_expects(monkeypatch: pytest.MonkeyPatch) -> None:
    from phasecat.services.cli import build_parser

    texts = _help_texts(monkeypatch)
    for cmd in ("synth-frame", "capture-agent", "worker", "status", "simulate", "extract", "calibrate",
                "catalogue", "render", "catalogue get", "catalogue serve", "capture-agent watch"):
        assert f"phasecat {cmd}" in texts, sorted(texts)
    problems: list[str] = []
    for name, text in texts.items():
        for pattern, what in (
            (r"\(default: None\)", "a default of None"),
            (r"\(default: [\(\[{]", "a Python repr as default"),
            (r"\['|\(\d+, \d+\)", "a Python list or tuple"),
            (r" object at 0x", "an object repr"),
            (r"\(default: (True|False)\)", "a flag's default"),
        ):
            if re.search(pattern, text):
                problems.append(f"{name}: {what}: {re.search(pattern, text).group(0)!r}")  # type: ignore[union-attr]
        for block in _option_blocks(text):
            if len(re.findall(r"\bdefault\b", block)) > 1:
                problems.append(f"{name}: doubled default: {block!r}")
    required = [
        (name, a) for name, p in all_parsers(build_parser()).items() for a in p._actions
        if a.required and a.option_strings
    ]
    assert required, "some options are required (e.g. extract --out)"
    for name, a in required:
        block = next(b for b in _option_blocks(texts[name]) if b.startswith(a.option_strings[0]))
        if "(default:" in block:
            problems.append(f"{name}: required option {a.option_strings[0]} shows a default")
    problems += [f"{o}: no help text" for o in options_without_help(build_parser())]
    assert not problems, "\n".join(problems)


def test_synth_help_names_the_wavelengths_the_code_uses(monkeypatch: pytest.MonkeyPatch) -> None:
    from phasecat.pipelines.phase import CHANNEL_WAVELENGTHS_NM

    wl = "/".join(f"{CHANNEL_WAVELENGTHS_NM[c]:g}" for c in "RGB")
    text = " ".join(_help_texts(monkeypatch)["phasecat synth-frame"].split())
    assert f"{wl} nm" in text, text


def test_help_runs_as_a_process() -> None:
    proc = _phasecat("catalogue", "get", "--help")
    assert proc.returncode == 0 and "--channel" in proc.stdout and "(default: None)" not in proc.stdout


def test_extraction_carries_medium_coefficients_and_conditions(frame: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    assert main([*_extract(frame, out), "--medium", "milk-diluted", "--sigma-t", "0.01,0.02,0.03",
                 "--sigma-s", "0.009", "--conditions", "dilution=1/100", "temperature_c=20"]) == 0
    res = ExtractionResult.model_validate_json(out.read_text())
    assert res.medium == "milk-diluted"
    assert {c.value: v.sigma_t for c, v in res.coefficients.items()} == {"R": 0.01, "G": 0.02, "B": 0.03}
    # typed: the ratio '1/100' is read as the dilution factor 100
    assert res.conditions is not None and res.conditions.compact() == {"dilution": 100.0, "temperature_c": 20.0}
    assert '"conditions":{"temperature_c":20.0,"dilution":100.0}' in out.read_text().replace(" ", "").replace("\n", "")
    assert main([*_extract(frame, out), "--medium", "Not A Slug"]) == 2


def test_render_takes_coefficients_and_dilution_from_the_extraction(frame: Path, tmp_path: Path) -> None:
    import argparse

    from phasecat.services.commands.render import _media_from_extraction

    out = tmp_path / "r.json"
    assert main([*_extract(frame, out), "--channels", "G", "--sigma-t", "0.02", "--sigma-s", "0.015",
                 "--conditions", "dilution=1/50"]) == 0
    args = argparse.Namespace(extraction=out, sigma_t=None, sigma_s=None, concentration=None)
    media, notes = _media_from_extraction(args)
    assert {c: (m[1], m[2]) for c, m in media.items()} == {c: (0.02, 0.015) for c in "RGB"}
    assert args.concentration == 50 and any("dilution" in n for n in notes)


def test_out_may_be_a_device(tmp_path: Path) -> None:
    """``--out /dev/null`` (the benchmarks' way to drop the result) writes into the device, never over it."""
    assert main(["simulate", "--depth-mm", "1", "--sigma-t", "1", "--sigma-s", "0.9", "--engine", "analytic",
                 "--channels", "G", "--no-progress", "--out", os.devnull]) == 0
    assert stat.S_ISCHR(os.stat(os.devnull).st_mode)
    assert not list(Path(os.devnull).parent.glob(".null.*"))


def test_reading_commands_create_no_database(tmp_path: Path) -> None:
    data = tmp_path / "phasecat-data"
    env = {k: v for k, v in os.environ.items() if not k.startswith("PHASECAT_")}
    env["PHASECAT_DATA_DIR"] = str(data)
    status = _phasecat("status", env=env, cwd=str(tmp_path))
    assert status.returncode == 4 and "no pipeline database" in status.stderr, status.stderr
    assert len(status.stderr.strip().splitlines()) == 1 and status.stdout == ""
    assert _phasecat("status", "--json", env=env, cwd=str(tmp_path)).returncode == 4
    render = _phasecat("render", "--medium", "milk", "--out", str(tmp_path / "p.png"), env=env, cwd=str(tmp_path))
    assert render.returncode == 4 and "no catalogue database" in render.stderr, render.stderr
    assert len(render.stderr.strip().splitlines()) == 1
    assert list(tmp_path.rglob("*.sqlite")) == []
