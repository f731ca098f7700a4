"""Extraction benchmark: run time against error for every estimator on the same frames, the 24 MP
timing split, and the paper's claim (plain estimator fine for g ≥ 0.7, failing for g ≤ 0.5).

Writes ``docs/benchmarks/extract.md`` and ``docs/benchmarks/extract_pareto.png``.
Run: ``python -m bench.bench_extract`` (``--quick`` for a smaller run).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench._plots import figure, save  # noqa: E402
from phasecat.pipelines.extract import ALGORITHM_VERSION, extract_frame_set  # noqa: E402
from phasecat.pipelines.rawio import read_raw  # noqa: E402
from phasecat.schemas import ExtractionOptions  # noqa: E402
from phasecat.testing.captures import all_orders_profile, errors, make_capture, rms  # noqa: E402

#: The paper's small-angle approximation is judged on its own ground too: shape error below this angle.
SMALL_ANGLE_DEG = 15.0

OUT_MD = ROOT / "docs" / "benchmarks" / "extract.md"
OUT_PNG = ROOT / "docs" / "benchmarks" / "extract_pareto.png"

CASES = [
    ("hg:0.8", 0.05),
    ("hg:0.95", 0.25),
    ("2hg:0.85,0.95,0.4", 0.5),
    ("mie:d=0.8um,m=1.1,sigma=0.4", 1.0),
]

# (label, method, ExtractionOptions fields)
VARIANTS: list[tuple[str, str, dict[str, Any]]] = [
    ("paper", "paper", {}),
    ("exact", "exact", {}),
    ("inverse (evidence)", "inverse", {}),
    ("inverse (GCV)", "inverse", {"regularisation_rule": "gcv"}),
    ("inverse (discrepancy)", "inverse", {"regularisation_rule": "discrepancy"}),
    ("inverse, coarse bins 0.6 mm", "inverse", {"radial_bin_mm": 0.6}),
    ("inverse, n_theta 91", "inverse", {"n_theta": 91}),
]


def shape_error(rel: np.ndarray) -> float:
    """rms relative error after the best constant scale α (least squares of α·p/p_true − 1; the
    paper's own Eq. 10 fits such a scale to the truth)."""
    q = 1.0 + np.asarray(rel, float)
    alpha = float(np.sum(q) / np.sum(q * q))
    return rms(alpha * q - 1.0)


def timed_extract(frames: list[Any], cap: Any, *, method: str, fields: dict[str, Any], repeat: int = 1) -> tuple[Any, float]:
    best = math.inf
    res = None
    for _ in range(repeat):
        opts = ExtractionOptions(method=method, ms_correction="off", **fields)
        t0 = time.perf_counter()
        res = extract_frame_set(frames, calibration=cap.calibration, coefficients=cap.coefficients, options=opts)
        best = min(best, time.perf_counter() - t0)
    return res, best


def estimator_table(tmp: Path, quick: bool) -> tuple[list[str], dict[str, list[tuple[float, float, float]]]]:
    rows = ["| case | estimator | time / frame (s) | rms rel. error | shape error (best scale) | within 3σ |",
            "| --- | --- | ---: | ---: | ---: | ---: |"]
    points: dict[str, list[tuple[float, float, float]]] = {v[0]: [] for v in VARIANTS}
    for spec, tau in CASES[: 2 if quick else None]:
        cap = make_capture(tmp / f"c{len(points)}{spec[:3]}{tau}", phase=spec, tau=tau, seed=31)
        frames = [read_raw(p) for p in cap.frames]  # decoded once, shared by every estimator
        for label, method, fields in VARIANTS:
            res, dt = timed_extract(frames, cap, method=method, fields=fields, repeat=1 if quick else 2)
            e = [errors(res, cap, ch) for ch in ("R", "G", "B")]
            rel = float(np.mean([rms(x["rel"]) for x in e]))
            shp = float(np.mean([shape_error(x["rel"]) for x in e]))
            cov = float(np.mean(np.concatenate([np.abs(x["z"]) <= 3 for x in e])))
            points[label].append((dt, rel, shp))
            rows.append(f"| {spec}, σt·L = {tau} | {label} | {dt:.3f} | {rel:.4f} | {shp:.4f} | {100 * cov:.0f} % |")
    return rows, points


def pareto_plot(points: dict[str, list[tuple[float, float, float]]]) -> None:
    fig, ax = figure((7.2, 4.8))
    for i, (label, pts) in enumerate(points.items()):
        if not pts:
            continue
        t = statistics.median(p[0] for p in pts)
        err = statistics.median(p[1] for p in pts)
        ax.scatter([p[0] for p in pts], [p[1] for p in pts], color=f"C{i}", alpha=0.35, s=18)
        ax.scatter([t], [err], color=f"C{i}", s=70, edgecolor="k", label=f"{label} (median)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    save(fig, ax, OUT_PNG, xlabel="extraction time per frame, 3 channels, 800×600 DNG (s)",
         ylabel="rms relative error over the measured range",
         title="extraction: run time vs error (each point one synthetic capture)")


def timing_24mp(tmp: Path, quick: bool) -> list[str]:
    cap = make_capture(tmp / "big", phase="hg:0.9", tau=0.25, pitch_mm=0.02, size=(6000, 4000),
                       center=(3100.3, 1950.7), seed=1)
    n = 2 if quick else 5
    decode = []
    for _ in range(n):
        t0 = time.perf_counter()
        frame = read_raw(cap.frames[0])
        decode.append(time.perf_counter() - t0)
    rows = ["| estimator | decode (LibRaw, once) | centre | crop + black/merge | binning (bincount) | "
            "inversion (3 channels) | total excl. decode |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for method in ("paper", "exact", "inverse"):
        runs = []
        for _ in range(n):
            res = extract_frame_set([frame], calibration=cap.calibration, coefficients=cap.coefficients,
                                    options=ExtractionOptions(method=method, ms_correction="off"))
            runs.append(res.timings_s)
        med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        rows.append(
            f"| {method} | {statistics.median(decode):.3f} | {med['center']:.3f} | {med['merge']:.3f} | "
            f"{med['binning']:.3f} | {med['inversion']:.3f} | **{med['total'] - med['decode']:.3f}** |"
        )
    return rows


def ms_table(tmp: Path, quick: bool) -> list[str]:
    """The multiple-scattering correction on frames holding every order (exact E1 + tracer E_ms), HG 0.9."""
    from phasecat.pipelines.phase import HenyeyGreenstein

    rows = ["| σt·L | albedo | rms error without correction | with correction | iterations | converged | "
            "tracer photons | correction time (s) |", "| ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: |"]
    cases = [(0.25, 0.8), (1.0, 1.0)] if quick else [(0.25, 0.8), (0.25, 1.0), (1.0, 0.8), (1.0, 1.0)]
    for tau, albedo in cases:
        print(f"bench_extract: ms correction τ = {tau}, a = {albedo}", flush=True)
        st = tau / 50.0
        prof = all_orders_profile(phase=HenyeyGreenstein(0.9), depth_mm=50.0, sigma_t=st, sigma_s=albedo * st,
                                  beam_radius_mm=0.5, r_max_mm=math.hypot(800, 600) * 0.1)
        cap = make_capture(tmp / f"ms{tau}{albedo}", phase="hg:0.9", tau=tau, albedo=albedo, center=(410.3, 290.7),
                           seed=5, profiles={c: prof for c in "RGB"})
        frames = [read_raw(p) for p in cap.frames]
        off = extract_frame_set(frames, calibration=cap.calibration, coefficients=cap.coefficients,
                                options=ExtractionOptions(ms_correction="off", channels=["G"]))
        on = extract_frame_set(frames, calibration=cap.calibration, coefficients=cap.coefficients,
                               options=ExtractionOptions(ms_correction="on", channels=["G"]))
        rep = on.diagnostics[0].ms_correction
        assert rep is not None
        before, after = rms(errors(off, cap, "G")["rel"]), rms(errors(on, cap, "G")["rel"])
        rows.append(f"| {tau} | {albedo} | {before:.4f} | {after:.4f} (×{before / after:.0f}) | {rep.iterations} | "
                    f"{'yes' if rep.converged else 'no'} | {rep.photons:,} | {on.timings_s.get('ms_correction', 0):.1f} |")
    return rows


def _try(fn: Any, *args: Any, **kwargs: Any) -> Any:
    """The result, or the ValueError an extraction refused with (reported in the table)."""
    t0 = time.perf_counter()
    try:
        return fn(*args, **kwargs)
    except ValueError as exc:
        return exc
    finally:
        print(f"  {time.perf_counter() - t0:.1f} s", flush=True)


def paper_claim(tmp: Path, quick: bool) -> list[str]:
    """Over g: the paper's estimator and ours on (a) single-scattering frames, σt·L = 0.25, and (b) the
    paper's own setting, L = 200 mm, σt = σs = 0.019 mm⁻¹ with every scattering order."""
    from phasecat.pipelines.phase import HenyeyGreenstein

    gs = (0.3, 0.5, 0.7, 0.9) if quick else (0.3, 0.5, 0.7, 0.8, 0.9, 0.95)
    rows = ["| g | paper, single scattering | inverse, single scattering | paper, paper's setting (all orders) | "
            "inverse, paper's setting, no correction | inverse + ms correction (iterations, converged) |",
            "| ---: | ---: | ---: | ---: | ---: | ---: |"]
    for g in gs:
        print(f"bench_extract: paper claim g = {g}", flush=True)
        spec = f"hg:{g}"
        a = make_capture(tmp / f"g{g}", phase=spec, tau=0.25, seed=41)
        fa = [read_raw(p) for p in a.frames]
        pa = _try(extract_frame_set, fa, calibration=a.calibration, coefficients=a.coefficients,
                               options=ExtractionOptions(method="paper", ms_correction="off", channels=["G"]))
        ia = _try(extract_frame_set, fa, calibration=a.calibration, coefficients=a.coefficients,
                               options=ExtractionOptions(method="inverse", ms_correction="off", channels=["G"]))
        L, st = 200.0, 0.019
        size, pitch = (800, 600), 0.4
        prof = all_orders_profile(phase=HenyeyGreenstein(g), depth_mm=L, sigma_t=st, sigma_s=st, beam_radius_mm=0.5,
                                  r_max_mm=math.hypot(*size) * pitch, photons=5_000_000 if quick else 20_000_000)
        b = make_capture(tmp / f"p{g}", phase=spec, tau=st * L, albedo=1.0, depth_mm=L, pitch_mm=pitch, size=size,
                         center=(410.3, 290.7), seed=42, profiles={c: prof for c in "RGB"})
        fb = [read_raw(p) for p in b.frames]
        pb = _try(extract_frame_set, fb, calibration=b.calibration, coefficients=b.coefficients,
                               options=ExtractionOptions(method="paper", ms_correction="off", channels=["G"]))
        ib = _try(extract_frame_set, fb, calibration=b.calibration, coefficients=b.coefficients,
                               options=ExtractionOptions(method="inverse", ms_correction="off", channels=["G"]))
        mb = _try(extract_frame_set, fb, calibration=b.calibration, coefficients=b.coefficients,
                               options=ExtractionOptions(method="inverse", ms_correction="on", channels=["G"],
                                                         ms_max_iterations=8 if quick else 16))
        cells = []
        for res, cap in ((pa, a), (ia, a), (pb, b), (ib, b), (mb, b)):
            if isinstance(res, Exception):
                cells.append(f"fails: {str(res)[:60]}")
                continue
            e = errors(res, cap, "G")
            se = shape_error(e["rel"])
            small = e["theta"] <= math.radians(SMALL_ANGLE_DEG)
            se_small = shape_error(e["rel"][small]) if small.sum() >= 3 else math.nan
            cells.append(f"{se_small:.3f} · {se:.3f} / {rms(e['rel']):.3f}{' ✓' if se < 0.1 else ''}")
        rep = None if isinstance(mb, Exception) else mb.diagnostics[0].ms_correction
        it = f" ({rep.iterations}, {'yes' if rep.converged else 'no'})" if rep else ""
        rows.append(f"| {g} | " + " | ".join(cells[:4]) + f" | {cells[4]}{it} |")
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_extract", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer cases and repeats")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        t0 = time.perf_counter()
        print("bench_extract: estimators", flush=True)
        est_rows, points = estimator_table(tmp, args.quick)
        pareto_plot(points)
        print(f"bench_extract: 24 MP timing ({time.perf_counter() - t0:.0f} s)", flush=True)
        big_rows = timing_24mp(tmp, args.quick)
        ms_rows = ms_table(tmp, args.quick)
        print(f"bench_extract: paper claim ({time.perf_counter() - t0:.0f} s)", flush=True)
        claim_rows = paper_claim(tmp, args.quick)
        wall = time.perf_counter() - t0
    md = [
        "## Extraction (`pipelines/extract`, " + ALGORITHM_VERSION + ")",
        "",
        "Synthetic captures from `phasecat.pipelines.synth` written as DNG and decoded by LibRaw: 800×600 Bayer, 0.1 mm "
        "pixels on the screen, L = 50 mm (θmax ≈ 45°), beam off-centre, shot + read noise, 14-bit clipping, "
        "single exposure (the spot saturates). Errors are over the measured range against the truth, averaged "
        "over R, G, B: *rms rel. error* of the normalised p (what a user gets), *shape error* the rms relative "
        "error after the best constant scale (the paper's Eq. 10 fits that scale to the truth), and the "
        "share of measured angles within 3σ of the stated uncertainty. Time is the whole extraction of one "
        "decoded frame (3 channels), the decode excluded (it is done once and shared by every estimator).",
        "",
        *est_rows,
        "",
        "![run time vs error](extract_pareto.png)",
        "",
        "### Full-size frame: 6000 × 4000 DNG (24 MP), three channels",
        "",
        "Median of repeated runs, seconds. Target on this 2-vCPU machine: < 1.5 s excluding the decode. "
        "The decode is done once per file and shared by every channel and estimator.",
        "",
        *big_rows,
        "",
        "### Multiple-scattering correction",
        "",
        "HG g = 0.9, L = 50 mm, frames holding every scattering order (exact E1 + E_ms from the photon tracer, "
        "20 M photons, another seed than the correction's own). rms relative error of the G channel over the "
        "measured range; the correction simulates E_ms with its current estimate (400 k photons per iteration).",
        "",
        *ms_rows,
        "",
        "### The paper's claim over g",
        "",
        f"Cells: shape error (rms relative, best scale) below {SMALL_ANGLE_DEG:g}° · over the whole measured range "
        "/ rms relative error of the normalised curve, G channel; ✓ marks a whole-range shape error under 10 %. "
        "Single scattering: L = 50 mm, σt·L = 0.25, albedo 0.9, frames without multiple scattering. Paper's "
        "setting: L = 200 mm, σt = σs = 0.019 mm⁻¹ (σt·L = 3.8), frames holding every scattering order "
        "(exact E1 + the photon tracer's E_ms), 0.4 mm pixels. The paper reports its estimator agreeing with "
        "HG for g ≥ 0.7 and failing for g ≤ 0.5.",
        "",
        *claim_rows,
        "",
        f"Benchmark wall time {wall:.0f} s. Regenerate: `python -m bench.bench_extract`.",
    ]
    OUT_MD.parent.mkdir(parents=True, exist_ok=True)
    OUT_MD.write_text("\n".join(md) + "\n", encoding="utf-8")
    print(f"wrote {OUT_MD} and {OUT_PNG}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
