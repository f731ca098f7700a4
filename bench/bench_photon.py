"""Photon tracer benchmark: throughput on the MCML case and error against run time.

Writes ``docs/benchmarks/photon.md`` and ``docs/benchmarks/photon_error_vs_time.png``.
Run: ``python -m bench.bench_photon`` (part of ``make bench``).

The MCML validation case: matched boundaries, σa = 1 mm⁻¹, σs = 9 mm⁻¹, g = 0.75, L = 0.2 mm;
reference Rd = 0.0973947, Tt = 0.6609577 (adding-doubling; van de Hulst: 0.09739 / 0.66096).
All engines run in this one process, interleaved and repeated, because the machine's two shared
vCPUs make absolute timings noisy: compare the numbers of one table with each other.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from bench._plots import figure, save
from phasecat.pipelines.photon import Medium, SlabScene
from phasecat.pipelines.photon.opencl import get_runtime, run_opencl
from phasecat.pipelines.photon.reference import run_reference
from phasecat.pipelines.photon.tally import BatchTallies

ROOT = Path(__file__).resolve().parent.parent
OUT_DIR = ROOT / "docs" / "benchmarks"
RD_REF, TT_REF = 0.0973947, 0.6609577

SCENE = SlabScene(depth_mm=0.2, media=(Medium("G", 10.0, 9.0, "hg:0.75"),), bins=50, r_max_mm=1.0)
MED = SCENE.media[0]


def _rd_tt(bt: BatchTallies) -> tuple[float, float, float]:
    rd = bt.scalar("diffuse_reflectance")
    tt = bt.scalar("unscattered_transmittance").value + bt.scalar("diffuse_transmittance").value
    return rd.value, rd.stderr, tt


def _timed(fn, *args, **kw) -> tuple[float, BatchTallies]:
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return time.perf_counter() - t0, out


def _whole_process(photons: int) -> float:
    """Wall time of `phasecat simulate` as a fresh process (imports, context, cached kernel build, JSON)."""
    cmd = [sys.executable, "-m", "phasecat.services.cli", "simulate", "--depth-mm", "0.2", "--sigma-t", "10", "--sigma-s",
           "9", "--phase", "hg:0.75", "--photons", str(photons), "--channels", "G", "--bins", "50", "--seed", "1",
           "--engine", "mc", "--no-progress", "--out", "/dev/null"]
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
    return time.perf_counter() - t0


def main() -> int:
    OUT_DIR.mkdir(parents=True, exist_ok=True)
    rt = get_runtime()
    # warm-up: build (or load from PoCL's cache) every variant once
    variants = {
        f"OpenCL, {rt.lanes} lanes per work-item (default)": {},
        "OpenCL, 8 lanes per work-item": {"lanes": 8},
        "OpenCL, scalar work-items in lock-step (barrier per step)": {"lanes": 1, "lockstep_barrier": True,
                                                                      "work_group_size": 64},
    }
    for kw in variants.values():
        run_opencl(SCENE, MED, photons=20_000, seed=99, **kw)
    run_reference(SCENE, MED, photons=20_000, seed=99)

    n_cl, n_np = 10_000_000, 1_000_000
    best: dict[str, tuple[float, int, tuple[float, float, float]]] = {}
    for _rep in range(2):
        for name, kw in variants.items():
            dt, bt = _timed(run_opencl, SCENE, MED, photons=n_cl, seed=1, **kw)
            if name not in best or dt < best[name][0]:
                best[name] = (dt, n_cl, _rd_tt(bt))
        dt, bt = _timed(run_reference, SCENE, MED, photons=n_np, seed=1)
        key = "NumPy reference tracer (float64)"
        if key not in best or dt < best[key][0]:
            best[key] = (dt, n_np, _rd_tt(bt))
    whole = min(_whole_process(n_cl) for _ in range(2))
    base = best["NumPy reference tracer (float64)"]
    base_rate = base[1] / base[0]

    # error against run time, both engines, fresh seeds per point
    counts_cl = [10_000, 30_000, 100_000, 300_000, 1_000_000, 3_000_000, 10_000_000, 30_000_000]
    counts_np = [10_000, 30_000, 100_000, 300_000, 1_000_000]
    rows: list[tuple[str, int, float, float, float, float]] = []
    for i, n in enumerate(counts_cl):
        dt, bt = _timed(run_opencl, SCENE, MED, photons=n, seed=1000 + i)
        rd, se, tt = _rd_tt(bt)
        rows.append(("OpenCL", n, dt, abs(rd - RD_REF), se, abs(tt - TT_REF)))
    for i, n in enumerate(counts_np):
        dt, bt = _timed(run_reference, SCENE, MED, photons=n, seed=2000 + i)
        rd, se, tt = _rd_tt(bt)
        rows.append(("NumPy", n, dt, abs(rd - RD_REF), se, abs(tt - TT_REF)))

    _plot(rows, OUT_DIR / "photon_error_vs_time.png")
    lines = [
        "## Photon tracer (`python -m bench.bench_photon`)",
        "",
        f"Device: {rt.description}. MCML case (σa = 1, σs = 9 mm⁻¹, g = 0.75, L = 0.2 mm, n = 1); "
        f"reference Rd = {RD_REF}, Tt = {TT_REF}. Best of 2 interleaved runs in one process.",
        "",
        "| engine | photons | seconds | M photons/s | × NumPy | Rd | Rd stderr | Tt |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, (dt, n, (rd, se, tt)) in best.items():
        rate = n / dt
        lines.append(f"| {name} | {n:,} | {dt:.3f} | {rate / 1e6:.2f} | {rate / base_rate:.0f} | {rd:.5f} | "
                     f"{se:.5f} | {tt:.5f} |")
    lines += [
        "",
        f"Whole process, `phasecat simulate … --photons 1e7 --channels G` (Python start, imports, OpenCL "
        f"context, kernel from PoCL's cache, JSON out): **{whole:.2f} s = {n_cl / whole / 1e6:.1f} M photons/s**.",
        "For comparison (issue 3, measured on this machine type): MCML 1.2.2 gcc -O3 4.5 M/s on one thread, "
        "MCX-CL on PoCL 0.56 M/s, a plain scalar PyOpenCL kernel 6.5 M/s.",
        "",
        "### Error of Rd and Tt against run time",
        "",
        "| engine | photons | seconds | \\|Rd − ref\\| | Rd stderr | \\|Tt − ref\\| |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for eng, n, dt, erd, se, ett in rows:
        lines.append(f"| {eng} | {n:,} | {dt:.3f} | {erd:.2e} | {se:.2e} | {ett:.2e} |")
    lines += [
        "",
        "![error vs time](benchmarks/photon_error_vs_time.png)",
        "",
        f"Largest |Rd − reference| / stderr in this table: {max(x[3] / x[4] for x in rows):.1f} (a float32 bias "
        "would make it grow with the photon count); the errors fall as 1/√N for both engines, so at equal "
        "error the kernel is faster by the throughput ratio above.",
        "",
        f"Why the default is fast: each work-item carries {rt.lanes} photons in the lanes of OpenCL vector types "
        "and advances every lane by one event per loop iteration, branch-free (select), with finished photons "
        "regenerated in place; Philox products use 64-bit lanes (PoCL's vector mul_hi is several times "
        "slower), the radial tally is one conflict-free masked scatter per event. PoCL's own work-group "
        "vectoriser (scalar work-items in lock-step, a barrier per step) only reaches 256-bit vectors here.",
        "",
    ]
    (OUT_DIR / "photon.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


def _plot(rows: list[tuple[str, int, float, float, float, float]], path: Path) -> None:
    fig, ax = figure((6.4, 4.2))
    for eng, marker in (("OpenCL", "o"), ("NumPy", "s")):
        r = [x for x in rows if x[0] == eng]
        t = np.array([x[2] for x in r])
        se = np.array([x[4] for x in r])
        err = np.array([x[3] for x in r])
        ax.loglog(t, se, marker + "-", label=f"{eng}: Rd standard error")
        ax.loglog(t, np.maximum(err, 1e-7), marker, mfc="none", label=f"{eng}: |Rd − reference|")
    save(fig, ax, path, xlabel="run time, s", ylabel="error of diffuse reflectance Rd",
         title="MCML case: error against run time", legend_size=8)


if __name__ == "__main__":
    sys.exit(main())
