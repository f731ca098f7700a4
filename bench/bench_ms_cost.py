"""Cost of the multiple-scattering correction: the fit's extract-1.3.0 photon schedule (analogue path
traces) against the default one, side by side in one process on the same frames.

Cases: a wine-like two-lobe medium (three channels, a three-exposure bracket) and the dense-media
frames of :mod:`bench.bench_dense` at σt·L 0.25, 1 and 3.8 (G channel).  Per case and schedule the
extraction runs ``--repeat`` times (alternating the schedules); the table gives the smallest MS time of
the runs (this machine's two vCPUs are shared, so the ratio of the minima is what to read), the
photons traced and the shape error against the truth.

Writes ``docs/benchmarks/ms_cost.md`` and puts that section into ``docs/benchmarks.md``.
Run: ``python -m bench.bench_ms_cost`` (``--repeat 3`` by default; ``--quick``: one run, wine only).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.__main__ import machine_summary  # noqa: E402
from phasecat.pipelines.extract import ALGORITHM_VERSION, extract_frame_set  # noqa: E402
from phasecat.pipelines.extract.ms import schedule as ms_fit  # noqa: E402
from phasecat.pipelines.phase.spec import parse_phase_spec  # noqa: E402
from phasecat.pipelines.rawio import read_raw  # noqa: E402
from phasecat.pipelines.synth import synthesize_campaign_frame, write_frame_set  # noqa: E402
from phasecat.schemas import Channel, ChannelCoefficients, ExtractionOptions, RigCalibration  # noqa: E402
from phasecat.testing.dense import dense_capture  # noqa: E402

OUT_MD = ROOT / "docs" / "benchmarks" / "ms_cost.md"
ALL_MD = ROOT / "docs" / "benchmarks.md"
HEADING = "## Multiple-scattering correction: cost at equal error (`python -m bench.bench_ms_cost`)"

WINE_PHASE = {"R": "2hg:0.90,0.80,-0.2", "G": "2hg:0.88,0.75,-0.25", "B": "2hg:0.85,0.70,-0.25"}
WINE_SIGMA_T = {"R": 0.012, "G": 0.030, "B": 0.026}
WINE_SIGMA_S = {"R": 0.008, "G": 0.006, "B": 0.005}
DENSE_TAUS = (0.25, 1.0, 3.8)
#: Shape error over these angles (degrees, where measured).
RANGE_DEG = (5.0, 60.0)


def shape_error(table: Any, truth: Any) -> float:
    """Median |α·p/p_true − 1| over the measured angles in :data:`RANGE_DEG` (α the least-squares scale)."""
    th = table.theta_array()
    deg = np.degrees(th)
    use = np.asarray(table.measured, bool) & (deg >= RANGE_DEG[0]) & (deg <= RANGE_DEG[1])
    q = table.values_array()[use] / np.asarray(truth.pdf(th[use]), float)
    if not q.size:
        return math.nan
    alpha = float(np.sum(q) / np.sum(q * q))
    return float(np.median(np.abs(alpha * q - 1.0)))


def wine_case(tmp: Path, k: int = 0) -> dict[str, Any]:
    cap = synthesize_campaign_frame(
        phase=WINE_PHASE, depth_mm=30.0, sigma_t=WINE_SIGMA_T, sigma_s=WINE_SIGMA_S, pixel_pitch_mm=0.15,
        size=(560, 420), exposures_s=(1 / 4000, 1 / 125, 1 / 8), seed=40 + k, orders="auto", rig_id="wine")
    written = write_frame_set(tmp / f"wine{k}" / "capture.dng", cap)
    return {
        "label": "wine-like 2HG, L 30 mm, R G B",
        "frames": [read_raw(p) for p in written.frames],
        "calibration": RigCalibration.model_validate({**cap.truth["calibration"], "rig_id": "wine"}),
        "coefficients": {Channel(c): ChannelCoefficients(sigma_t=WINE_SIGMA_T[c], sigma_s=WINE_SIGMA_S[c])
                         for c in "RGB"},
        "channels": ["R", "G", "B"],
        "truth": {c: parse_phase_spec(WINE_PHASE[c]) for c in "RGB"},
    }


def dense_case(tmp: Path, tau: float, k: int = 0) -> dict[str, Any]:
    d = tmp / f"dense{tau}_{k}"
    d.mkdir(parents=True)
    cap = dense_capture(d, phase="hg:0.9", tau=tau, albedo=0.95, seed=5 + k, ms_seed=99 + k)
    return {
        "label": f"dense HG 0.9, σt·L {tau:g}, G", "frames": [read_raw(p) for p in cap.frames],
        "calibration": cap.calibration, "coefficients": cap.coefficients, "channels": ["G"],
        "truth": {"G": cap.truth_model("G")},
    }


def cpu_note() -> str:
    """The machine line, with the vector extension the tracer's float rounding depends on."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        flags = ""
    return machine_summary() + (", AVX-512" if " avx512f" in flags else "")


def run_once(case: dict[str, Any], schedule: ms_fit.Schedule, seed: int) -> dict[str, Any]:
    with ms_fit.use_schedule(schedule):
        res = extract_frame_set(case["frames"], calibration=case["calibration"], coefficients=case["coefficients"],
                                options=ExtractionOptions(ms_correction="on", channels=case["channels"],
                                                          ms_seed=seed))
    reps = [d.ms_correction for d in res.diagnostics if d.ms_correction is not None]
    errs = [shape_error(res.table(c), case["truth"][c]) for c in case["channels"]]
    return {"ms_s": float(res.timings_s.get("ms_correction", math.nan)),
            "photons": sum(r.photons for r in reps), "converged": all(r.converged for r in reps),
            "shape": float(np.mean(errs)), "flags": sorted({f.code for f in res.quality_flags})}


def measure(build: Any, repeat: int) -> tuple[str, dict[str, list[dict[str, Any]]]]:
    """Run k (k = 0 … ``repeat`` − 1) on the frames ``build(k)`` (their own noise and E_ms realisation),
    both schedules with the tracer seed k + 1."""
    runs: dict[str, list[dict[str, Any]]] = {ms_fit.LEGACY.name: [], ms_fit.LEAN.name: []}
    label = ""
    for k in range(repeat):
        case = build(k)
        label = case["label"]
        for schedule in (ms_fit.LEGACY, ms_fit.LEAN):
            r = run_once(case, schedule, seed=k + 1)
            runs[schedule.name].append(r)
            print(case["label"], schedule.name, r, flush=True)
    return label, runs


def row(label: str, runs: dict[str, list[dict[str, Any]]]) -> str:
    old, new = runs[ms_fit.LEGACY.name], runs[ms_fit.LEAN.name]
    t_old = min(r["ms_s"] for r in old)
    t_new = min(r["ms_s"] for r in new)
    conv = "".join("✓" if r["converged"] else "✗" for r in old) + " / " + \
        "".join("✓" if r["converged"] else "✗" for r in new)
    def mean(runs: list[dict[str, Any]], key: str) -> float:
        return float(np.mean([r[key] for r in runs]))

    return (f"| {label} | {t_old:.2f} / {t_new:.2f} | **{t_old / t_new:.1f}×** | "
            f"{mean(old, 'photons') / 1e6:.2f} M / {mean(new, 'photons') / 1e6:.2f} M | "
            f"{100 * mean(old, 'shape'):.3f} % / {100 * mean(new, 'shape'):.3f} % | {conv} |")


def splice(section: str) -> None:
    """Put ``section`` into docs/benchmarks.md: in place of its earlier version, else before the photon
    tracer's section (the sections' alphabetical order)."""
    text = ALL_MD.read_text(encoding="utf-8")
    start = text.find(HEADING)
    if start >= 0:
        end = text.find("\n## ", start + len(HEADING))
        text = text[:start] + section.rstrip() + "\n" + (text[end:] if end >= 0 else "")
    else:
        at = text.find("\n## Photon tracer (")
        at = at + 1 if at >= 0 else len(text)
        text = text[:at] + section.rstrip() + "\n\n" + text[at:]
    ALL_MD.write_text(text, encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    repeat = 1 if args.quick else max(1, args.repeat)
    lines = [
        HEADING,
        "",
        f"Algorithm {ALGORITHM_VERSION}; {cpu_note()} (shared with other work).  The Gauss–Newton "
        f"fit under the extract-1.3.0 schedule (`{ms_fit.LEGACY.name}`: analogue path traces) and the "
        f"default (`{ms_fit.LEAN.name}`: {ms_fit.LEAN.describe()}), on the same decoded frames in one "
        f"process: {repeat} frame sets per case (their own noise and, dense, their own E_ms realisation: at "
        "these shape errors the frames' realisation matters more than the fit), both schedules on each, the "
        "tracer seed k for set k.  MS seconds: the smallest `timings_s['ms_correction']` of the runs; "
        "photons: all the correction "
        "traced (start included), mean over the runs; shape error: median "
        f"|α·p/p_true − 1| over the measured angles in {RANGE_DEG[0]:g}°–{RANGE_DEG[1]:g}° (mean over the "
        "channels), mean over the runs; converged: every channel, per run.  Wine-like: L = 30 mm, 560 × 420 px at 0.15 mm, "
        "bracket 1/4000, 1/125, 1/8 s, σt = 0.012, 0.030, 0.026 and σs = 0.008, 0.006, 0.005 mm⁻¹.  "
        "Dense: the frames of the dense-media section (HG 0.9, albedo 0.95, L = 50 mm).",
        "",
        f"The default applies below σs·L = {ms_fit.LEAN.max_sigma_s_l:g} (the wine-like channels: 0.15–0.24; dense "
        "σt·L 0.25: 0.24); the denser cases run the extract-1.3.0 schedule under both names, so their rows "
        "show the run-to-run spread of the timing (same photons, same curve).  Why the cut and what limits "
        "the gain: docs/design-notes.md, *Forced paths and a scout trace*.",
        "",
        "| case | MS s old / new | ratio | photons old / new | shape error old / new | converged old / new |",
        "| --- | ---: | ---: | ---: | ---: | --- |",
    ]
    with tempfile.TemporaryDirectory() as tmp:
        cases = [lambda k: wine_case(Path(tmp), k)]
        if not args.quick:
            cases += [lambda k, tau=tau: dense_case(Path(tmp), tau, k) for tau in DENSE_TAUS]
        for build in cases:
            lines.append(row(*measure(build, repeat)))
            print(lines[-1], flush=True)
    section = "\n".join(lines) + "\n"
    OUT_MD.write_text(section, encoding="utf-8")
    if not args.quick:
        splice(section)
    print(section)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
