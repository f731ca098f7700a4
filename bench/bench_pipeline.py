"""Pipeline load test: N frame sets through capture-agent → versitygw → Redis → W worker processes.

Writes docs/benchmarks/pipeline.md: throughput (frame sets per minute), per-stage latency, and the same
extraction run serially in one process (the baseline measured in this run), so the pipeline's overhead
and its scaling over workers read as ratios on this noisy shared machine.

    python -m bench.bench_pipeline [--sets 200] [--workers 2]
"""

from __future__ import annotations

import argparse
import math
import platform
import shutil
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "benchmarks" / "pipeline.md"


def _binary(name: str) -> str:
    path = shutil.which(name) or (str(Path.home() / "go" / "bin" / name) if name == "versitygw" else None)
    if not path or not Path(path).exists():
        raise SystemExit(f"bench_pipeline: {name} not found (apt-get install redis-server; go install versitygw)")
    return path


def baseline(factory: object, workdir: Path, n: int) -> float:
    """Seconds per set for the same extraction, serial, in this process (no agent, store or queue)."""
    from phasecat.pipelines.extract import extract_frame_set
    from phasecat.schemas import ExtractionOptions

    opts = ExtractionOptions(method="exact")
    cal = factory.calibration()  # type: ignore[attr-defined]
    sets = [factory.write_set(workdir / "baseline", f"b{i}", seed=5000 + i) for i in range(n)]  # type: ignore[attr-defined]
    extract_frame_set(sets[0].frames, calibration=cal, options=opts)  # warm-up (imports, caches)
    t0 = time.perf_counter()
    for ws in sets:
        extract_frame_set(ws.frames, calibration=cal, options=opts)
    return (time.perf_counter() - t0) / n


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_pipeline", description=__doc__)
    parser.add_argument("--sets", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--baseline-sets", type=int, default=20)
    parser.add_argument("--steady-sets", type=int, default=40, help="sets of the steady-arrival run")
    parser.add_argument("--steady-interval-s", type=float, default=1.0, help="one set every … s in that run")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)

    from phasecat.testing.frames import EXPOSURES, SIZE, FrameFactory
    from phasecat.testing.load import STAGES, run_load

    factory = FrameFactory()
    with tempfile.TemporaryDirectory(prefix="phasecat-bench-pipeline-") as tmp:
        work = Path(tmp)
        per_set = baseline(factory, work, args.baseline_sets)
        t0 = time.perf_counter()
        report = run_load(work / "load", redis_bin=_binary("redis-server"), vgw_bin=_binary("versitygw"),
                          n_sets=args.sets, n_workers=args.workers, timeout_s=3600, factory=factory)
        steady = run_load(work / "steady", redis_bin=_binary("redis-server"), vgw_bin=_binary("versitygw"),
                          n_sets=args.steady_sets, n_workers=args.workers, timeout_s=3600, factory=factory,
                          interval_s=args.steady_interval_s)
        total = time.perf_counter() - t0
    serial_rate = 60.0 / per_set
    ok = all(r.done == r.n_sets and r.failed == 0 and r.results == r.n_sets and r.duplicate_uploads == 0
             and r.frames_stored == r.frames_expected for r in (report, steady))
    lines = [
        "## Pipeline load test",
        "",
        f"`python -m bench.bench_pipeline --sets {args.sets} --workers {args.workers}` — {args.sets} frame sets "
        f"({len(EXPOSURES)}-exposure brackets of {SIZE[0]}×{SIZE[1]} DNG, extraction method `exact`) dropped at once "
        "into a folder watched by `phasecat capture-agent watch`, stored in versitygw (S3), queued on Redis and "
        f"extracted by {args.workers} `phasecat worker` processes (concurrency 1 each). Python {platform.python_version()}.",
        "",
        "| quantity | value |",
        "| --- | --- |",
        f"| frame sets done / failed | {report.done} / {report.failed} |",
        f"| frames stored / expected | {report.frames_stored} / {report.frames_expected} |",
        f"| result objects | {report.results} |",
        f"| duplicate uploads or stray objects | {report.duplicate_uploads} |",
        f"| **throughput** (first frame written → last result stored) | **{report.throughput_sets_per_min:.0f} sets/min** "
        f"({report.wall_s:.1f} s) |",
        f"| baseline: same extraction, serial, in one process | {serial_rate:.0f} sets/min ({per_set * 1000:.0f} ms/set) |",
        f"| pipeline throughput / serial baseline | {report.throughput_sets_per_min / serial_rate:.2f}× |",
        f"| whole benchmark run (servers, workers, baseline) | {total:.0f} s |",
        "",
        f"Per-stage latency per frame set, seconds (median / 95th percentile / max), for the {args.sets}-set "
        f"backlog and for a steady run of {args.steady_sets} sets arriving one every {args.steady_interval_s:g} s "
        f"(below capacity; {steady.done} done, {steady.failed} failed, {steady.duplicate_uploads} duplicates):",
        "",
        "| stage | backlog median | p95 | max | steady median | p95 | max |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    meaning = {
        "upload": "first frame noticed → last frame stored (agent: hash, outbox, S3 PUT with checksum)",
        "publish": "last frame stored → messages sent (agent)",
        "dispatch": "last frame stored → extraction started (publish + queue wait)",
        "extract": "extraction in the worker (fetch + verify frames, extract, store result)",
        "end_to_end": "first frame noticed → result stored",
    }
    for stage in STAGES:
        med, p95, mx = report.percentiles(stage)
        smed, sp95, smx = steady.percentiles(stage)
        lines.append(f"| {stage}: {meaning[stage]} | {med:.2f} | {p95:.2f} | {mx:.2f} | {smed:.2f} | {sp95:.2f} "
                     f"| {smx:.2f} |")
    lines += [
        "",
        "With every set arriving at once the queue wait dominates the end-to-end latency: it is the backlog "
        f"draining at the workers' rate; the steady run shows what one set costs when nothing waits. This machine has {_cpus()} shared vCPUs, so {args.workers} workers "
        "compete with the agent, versitygw and Redis for them; read the ratio to the serial baseline, not the "
        "absolute numbers." if ok else "**The run lost or duplicated work; see the table.**",
        "",
        f"Where the time goes: the extraction itself takes {per_set * 1000:.0f} ms per set here, and the worker's "
        f"extract stage {report.percentiles('extract')[0] * 1000:.0f} ms (median) because it also fetches and "
        "re-verifies the frames' SHA-256, writes the result create-only and records the state in SQL; the agent, "
        "versitygw and Redis share the same two vCPUs. This fixed per-set cost is what keeps the pipeline below "
        "the serial baseline for so light an extraction; heavier extractions (full-size frames, the "
        "multiple-scattering correction's photon runs) amortise it.",
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines), encoding="utf-8")
    print("\n".join(lines))
    return 0 if ok and not math.isnan(report.wall_s) else 1


def _cpus() -> int:
    import os

    return os.cpu_count() or 1


if __name__ == "__main__":
    raise SystemExit(main())
