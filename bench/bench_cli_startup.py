"""Start-up of the catalogue's query commands against ``phasecat --help``, in one run.

Writes docs/benchmarks/cli_startup.md.

A SQLite catalogue like the demo's (medium ``milk-diluted``, three channels, ``--versions`` versions each) is
built in a temporary folder, then each command runs ``--runs`` times as its own process (``phasecat``
console script of this interpreter), interleaved with ``phasecat --help``, the baseline: the wall time
and the CPU time (user + system, from ``wait4``) of each run; the table gives medians and their ratio
to the baseline of the same run.  Text under a ``### Earlier runs`` heading of the section is kept.  The commands run with their bytecode cached (``PYTHONPYCACHEPREFIX`` in
the temporary folder, written by a first run of each; ``PYTHONDONTWRITEBYTECODE`` unset), as an installed
package has it: compiling the sources again in every run would be measured otherwise.

    python -m bench.bench_cli_startup [--runs 15] [--versions 7]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "benchmarks" / "cli_startup.md"
KEPT = "### Earlier runs"
SLUG = "milk-diluted"

COMMANDS: tuple[tuple[str, ...], ...] = (
    ("--help",),
    ("catalogue", "ls", "--q", "milk"),
    ("catalogue", "history", SLUG, "--channel", "G"),
    ("catalogue", "get", SLUG, "--channel", "G", "--version", "latest"),
)


def build_catalogue(data: Path, versions: int) -> None:
    """The demo's shape: one medium, R/G/B, ``versions`` published versions of each."""
    # lazy: the catalogue and NumPy stay out of this process until the catalogue is built
    from phasecat.schemas.catalogue import PublishRequest
    from phasecat.services.catalogue.local import LocalCatalogue
    from phasecat.testing.catalogue import hg_table

    cat = LocalCatalogue(f"sqlite:///{data / 'catalogue.sqlite'}")
    for i in range(versions):
        tables = [hg_table(0.9 + 0.01 * i, ch, n=181, seed=10 * i + k) for k, ch in enumerate("RGB")]
        cat.publish(SLUG, PublishRequest(tables=tables, campaign="demo-campaign"),
                    medium_name="Whole milk, diluted 1:400")


def phasecat_command() -> list[str]:
    script = Path(sys.executable).with_name("phasecat")
    return [str(script)] if script.exists() else [sys.executable, "-m", "phasecat.services.cli"]


def run_once(argv: list[str], env: dict[str, str]) -> tuple[float, float]:
    """Wall and CPU seconds (user + system of the child) of one run."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode() if proc.stderr else ""
    if proc.returncode != 0:
        raise SystemExit(f"bench_cli_startup: {argv[1:]} failed ({proc.returncode}): {err}")
    return wall, usage.ru_utime + usage.ru_stime


def measure(runs: int, env: dict[str, str]) -> dict[tuple[str, ...], tuple[list[float], list[float]]]:
    base = phasecat_command()
    times: dict[tuple[str, ...], tuple[list[float], list[float]]] = {c: ([], []) for c in COMMANDS}
    for c in COMMANDS:  # warm the file cache and the bytecode
        run_once([*base, *c], env)
    for _ in range(runs):
        for c in COMMANDS:  # interleaved: the baseline sees the same load as the commands
            wall, cpu = run_once([*base, *c], env)
            times[c][0].append(wall)
            times[c][1].append(cpu)
    return times


def report(times: dict[tuple[str, ...], tuple[list[float], list[float]]], runs: int, versions: int,
           machine: str) -> str:
    base_wall = statistics.median(times[COMMANDS[0]][0])
    base_cpu = statistics.median(times[COMMANDS[0]][1])
    rows = []
    for c, (walls, cpus) in times.items():
        wall, cpu = statistics.median(walls), statistics.median(cpus)
        rows.append(f"| `phasecat {' '.join(c)}` | {wall * 1000:.0f} ms | {wall / base_wall:.2f}× "
                    f"| {cpu * 1000:.0f} ms | {cpu / base_cpu:.2f}× |")
    return "\n".join([
        "## Catalogue query start-up (`python -m bench.bench_cli_startup`)",
        "",
        f"`python -m bench.bench_cli_startup --runs {runs} --versions {versions}` — a SQLite catalogue of one "
        f"medium, three channels, {versions} versions each; every command is its own process, median of "
        f"{runs} runs interleaved with the baseline `phasecat --help`; CPU = user + system of the process. "
        f"On {machine}.",
        "",
        "| command | wall (median) | × `--help` | CPU (median) | × `--help` |",
        "|---|---|---|---|---|",
        *rows,
        "",
    ])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_cli_startup", description=__doc__)
    parser.add_argument("--runs", type=int, default=15)
    parser.add_argument("--versions", type=int, default=7)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    data = Path(tempfile.mkdtemp(prefix="bench-cli-startup-"))
    try:
        build_catalogue(data, args.versions)
        env = {k: v for k, v in os.environ.items() if not k.startswith("PHASECAT_") and k != "PYTHONDONTWRITEBYTECODE"}
        env["PHASECAT_DATA_DIR"] = str(data)
        env["PYTHONPYCACHEPREFIX"] = str(data / "pycache")
        times = measure(args.runs, env)
    finally:
        shutil.rmtree(data, ignore_errors=True)
    # lazy: bench.__main__ is the runner; only its machine line is needed, once
    from bench.__main__ import machine_summary

    text = report(times, args.runs, args.versions, machine_summary())
    if args.out.exists() and KEPT in (old := args.out.read_text(encoding="utf-8")):
        text += "\n" + old[old.index(KEPT):]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
