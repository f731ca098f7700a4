"""Batch re-extraction: throughput with 1 and 2 worker processes, and the cost of a no-op re-run.

Writes docs/benchmarks/reextract.md.

* **Throughput**: an archive of ``--sets`` frame sets (small synthetic brackets, extracted once through the
  embedded pipeline) is copied twice; each copy is re-extracted with ``--method exact`` — one by a worker
  with one process, the other with two — and the wall time from submitting to the last item done gives
  frame sets per minute.  Same archive, same work, measured back to back in one run: read the ratio.
* **No-op re-run**: an archive of ``--noop-sets`` stored sets whose re-extraction results are already
  stored (requests, results and job rows written directly — the same objects a real run leaves); the
  planner must skip every item without a task; its wall time is the cost of checking the archive.

    python -m bench.bench_reextract [--sets 12] [--noop-sets 200]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "benchmarks" / "reextract.md"


def build_archive(data: Path, frames: Path, n: int) -> None:
    """``n`` frame sets through agent → store → queue → one worker → catalogue (the archive to re-extract)."""
    from phasecat.services.embedded import run_embedded_campaign
    from phasecat.testing.frames import FrameFactory

    factory = FrameFactory()
    for i in range(n):
        factory.write_set(frames, f"set{i:03d}", seed=100 + i)
    run = run_embedded_campaign(frames, rig_id="rig-1", campaign="bench", medium="bench-medium",
                                calibration=factory.calibration(), data_dir=data, publish="published",
                                render_previews=False, timeout_s=3600)
    if len(run.done) != n:
        raise SystemExit(f"bench_reextract: archive incomplete: {len(run.done)}/{n} done, {len(run.failed)} failed")


def timed_reextract(data: Path, concurrency: int) -> tuple[float, int]:
    from phasecat.schemas import EstimatorMethod
    from phasecat.services.embedded import embedded_settings, start_worker
    from phasecat.services.reextract import reextract

    settings = embedded_settings(data, publish="published", render_previews=False)
    worker = start_worker(settings, queues="extract,photon", concurrency=concurrency)
    try:
        time.sleep(3.0)  # let the pool start before the clock does
        t0 = time.perf_counter()
        report = reextract(settings, campaign="bench", method=EstimatorMethod.EXACT, wait=True, timeout_s=3600,
                           check=worker.check)
        wall = time.perf_counter() - t0
    finally:
        worker.stop()
    if report.failed or report.done != report.submitted:
        raise SystemExit(f"bench_reextract: {report.as_dict()}")
    return wall, report.done


def noop_archive(data: Path, n: int) -> float:
    """Seconds of a re-extraction over ``n`` stored sets whose new results all exist (asserts zero tasks)."""
    from phasecat.pipelines.extract import ALGORITHM_VERSION
    from phasecat.schemas import (
        EstimatorMethod,
        ExtractionRequest,
        ExtractionResult,
        FrameRef,
        PhaseFunctionTable,
        RigCalibration,
    )
    from phasecat.services.embedded import embedded_settings
    from phasecat.services.jobs import JobStore, State
    from phasecat.services.keys import frame_key, request_object_key, result_object_key
    from phasecat.services.reextract import plan_and_submit
    from phasecat.services.stores import open_store

    settings = embedded_settings(data, publish="off", render_previews=False)
    settings.ensure_dirs()
    store = open_store(settings)
    jobs = JobStore(settings.database.url)
    table = PhaseFunctionTable(channel="G", theta=[0.0, 1.0, 3.14159265], values=[0.3, 0.05, 0.01], g=0.5)
    cal = RigCalibration(rig_id="rig-1", depth_mm=20.0, pixel_pitch_mm=0.2)
    for i in range(n):
        sha = f"{i:064x}"
        req = ExtractionRequest(frame_set_id=f"noop:{i}", medium="noop", campaign="noop", calibration=cal,
                                frames=[FrameRef(sha256=sha, object_key=frame_key(sha), size_bytes=1, rig_id="rig-1",
                                                 medium="noop", campaign="noop")])
        key = req.result_key(ALGORITHM_VERSION)
        store.put_json(request_object_key(key), req)
        # the re-extraction with method exact already ran: its result is stored under its own key
        done = req.model_copy(update={"options": req.options.model_copy(update={"method": EstimatorMethod.EXACT})})
        new_key = done.result_key(ALGORITHM_VERSION)
        result = ExtractionResult(method="exact", channels=[table], algorithm_version=ALGORITHM_VERSION,
                                  result_key=new_key, medium="noop", frame_set_id=req.frame_set_id)
        store.put_json(result_object_key("extraction", new_key), result)
        jobs.ensure_set(req.frame_set_id, campaign="noop", medium="noop", rig_id="rig-1", frames_expected=1)
        jobs.advance(req.frame_set_id, State.DONE, result_key=key, result_object_key=result_object_key("extraction", key))
    sent: list[str] = []
    t0 = time.perf_counter()
    report = plan_and_submit(settings, store=store, jobs=jobs, send=lambda r, t: sent.append(t), campaign="noop",
                             method=EstimatorMethod.EXACT)
    wall = time.perf_counter() - t0
    if sent or report.skipped != n:
        raise SystemExit(f"bench_reextract: the no-op run sent {len(sent)} task(s), skipped {report.skipped}/{n}")
    return wall


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_reextract", description=__doc__)
    parser.add_argument("--sets", type=int, default=12)
    parser.add_argument("--noop-sets", type=int, default=200)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="phasecat-bench-reextract-") as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        build_archive(root / "archive", root / "frames", args.sets)
        t_archive = time.perf_counter() - t0
        shutil.copytree(root / "archive", root / "one")
        shutil.copytree(root / "archive", root / "two")
        w1, n1 = timed_reextract(root / "one", 1)
        w2, n2 = timed_reextract(root / "two", 2)
        noop = noop_archive(root / "noop", args.noop_sets)
    rate1, rate2 = 60 * n1 / w1, 60 * n2 / w2
    text = f"""## Batch re-extraction (`phasecat reextract`)

`python -m bench.bench_reextract --sets {args.sets} --noop-sets {args.noop_sets}` — embedded mode (SQLite broker
and job tables, local object store). An archive of {args.sets} synthetic frame sets (400 × 300 RGGB, two
exposures; extracted once through the pipeline in {t_archive:.0f} s) is copied twice and each copy re-extracted
with `--method exact`, once by a worker with one process and once with two, back to back.

| worker processes | frame sets | wall (submit → last done) | frame sets / min |
|---|---|---|---|
| 1 | {n1} | {w1:.1f} s | {rate1:.1f} |
| 2 | {n2} | {w2:.1f} s | {rate2:.1f} |

Scaling 1 → 2 processes: **{rate2 / rate1:.2f}×** (this machine has two shared vCPUs, about 1.15 cores of
throughput; the multiple-scattering photon tracing of each set uses the CPU OpenCL device too).

No-op re-run over **{args.noop_sets} stored sets** whose re-extraction results already exist: **{noop:.2f} s**
({1000 * noop / args.noop_sets:.1f} ms per set: one request read, one key, one existence check, one row),
**0 tasks submitted** (asserted).
"""
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
