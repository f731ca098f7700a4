"""The photon tracer against an independent forward model built from Mitsuba 3, at dense settings.

The all-orders screen irradiance per annulus out to θ = 70° from a pencil beam: index-matched HG 0.9
at σt·L = 1 (L = 50 mm, albedo 0.95) and at the paper's σt·L = 3.8 (L = 200 mm, σt = σs = 0.019
mm⁻¹), a Mie table (1 µm, m = 1.2, 600 nm) at σt·L = 1, and HG 0.9 at σt·L = 1 in water (n = 1.33)
under air (Fresnel and total internal reflection at the top); from the OpenCL tracer and from
Mitsuba's ``volpath`` by reciprocity (``phasecat.pipelines.photon.crosscheck``; docs/physics.md §5).  Writes
``docs/benchmarks/crosscheck.md`` and ``docs/benchmarks/crosscheck.png``.

    python -m bench.bench_crosscheck [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from phasecat.pipelines.photon.crosscheck import CrossCase, compare_screens, mitsuba_screen, tracer_screen

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "benchmarks" / "crosscheck.md"
OUT_PNG = ROOT / "docs" / "benchmarks" / "crosscheck.png"

#: title → (L mm, σt mm⁻¹, albedo, phase, n of the liquid under air); the Mie table goes through the tracer's inverse-CDF table and
#: Mitsuba's ``tabphase``
CASES = {
    "HG 0.9, σt·L = 1 (L = 50 mm, albedo 0.95)": (50.0, 0.02, 0.95, "hg:0.9", 1.0),
    "HG 0.9, σt·L = 3.8, the paper's (L = 200 mm, σt = σs = 0.019 mm⁻¹)": (200.0, 0.019, 1.0, "hg:0.9", 1.0),
    "Mie 1 µm, σt·L = 1 (L = 50 mm, albedo 0.95)": (50.0, 0.02, 0.95, "mie:d=1um,m=1.2,wl=600nm", 1.0),
    "HG 0.9, σt·L = 1, water under air (L = 50 mm, albedo 0.95, n = 1.33)": (50.0, 0.02, 0.95, "hg:0.9", 1.33),
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="12 annuli and small budgets")
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    annuli, photons, spp, batches = (12, 4_000_000, 6000, 32) if args.quick else (24, 20_000_000, 25_000, 32)
    sections: list[str] = []
    results = []
    for title, (L, st, alb, phase, n) in CASES.items():
        case = CrossCase(depth_mm=L, sigma_t=st, albedo=alb, phase=phase, annuli=annuli, n_medium=n)
        t0 = time.perf_counter()
        a = tracer_screen(case, photons=photons, seed=7)
        single = tracer_screen(case, photons=photons, seed=7, order="single")
        ta = time.perf_counter() - t0
        t0 = time.perf_counter()
        b = mitsuba_screen(case, spp=spp, batches=batches, seed=11)
        tb = time.perf_counter() - t0
        c = compare_screens(a, b)
        results.append((title, case, c))
        print(f"{title}: {c.outside} annuli beyond 3σ (allowed {c.allowed}), χ²/dof {c.chi2_per_dof:.2f}, "
              f"transmitted pull {c.transmitted_pull:+.2f}; tracer {ta:.0f} s, Mitsuba {tb:.0f} s", flush=True)
        ms_share = 1.0 - single.irradiance / a.irradiance
        rows = [f"| {i} | {r:.1f} | {th:.1f} | {va:.4e} ± {a.stderr[i] / va:.1%} | {vb:.4e} ± {b.stderr[i] / vb:.1%} | "
                f"{p:+.2f} | {ms_share[i]:.2f} |" for i, r, th, va, vb, p in c.rows(L)]
        verdict = "agree within noise" if c.agree else "**disagree beyond noise**"
        sections += [
            f"### {title}",
            "",
            f"{verdict}: {c.outside} of {annuli} annuli beyond 3σ (at most {c.allowed} allowed), "
            f"χ²/dof = {c.chi2_per_dof:.2f}.  Power reaching the screen inside the walls: tracer "
            f"{a.transmitted:.5f} ± {a.transmitted_stderr:.5f}, Mitsuba {b.transmitted:.5f} ± "
            f"{b.transmitted_stderr:.5f} ({c.transmitted_pull:+.2f} σ).  Tracer: {a.samples:,} photons, "
            f"{ta:.0f} s (both order sets); Mitsuba: {b.samples:,} sensor paths, {tb:.0f} s ({b.label}).",
            "",
            "| annulus | r mm | θ ° | tracer Ē mm⁻² | Mitsuba Ē mm⁻² | (tracer − Mitsuba)/σ | orders ≥ 2 share |",
            "| --- | --- | --- | --- | --- | --- | --- |",
            *rows,
            "",
        ]
    _plot(results)
    head = [
        "## Photon tracer against Mitsuba 3 at dense settings (`bench/bench_crosscheck.py`)",
        "",
        "All-orders screen irradiance Ē per unit beam power on equal-width annuli out to θ = atan(r/L) = 70°:",
        "pencil beam, absorbing walls at 3·r_max, index-matched surfaces unless n is given (then air above,",
        "the screen side matched).  Tracer: the OpenCL kernel (batch-means errors over 64 photon batches).  Mitsuba: `volpath` with annulus emitters and a",
        "`radiancemeter` at the beam entry (reciprocity; errors from independent seeds).  Test: |a − b| ≤",
        "3·√(σa² + σb²) per annulus, at most one annulus in 20 (and at least one) outside; ± values are",
        "relative standard errors.  *orders ≥ 2 share*: the tracer's multiply scattered fraction of Ē.",
        "",
        "![tracer against Mitsuba per annulus](benchmarks/crosscheck.png)",
        "",
    ]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(head + sections), encoding="utf-8")
    print(f"bench_crosscheck: wrote {out} and {OUT_PNG}")
    return 0 if all(c.agree for _, _, c in results) else 1


def _plot(results: list) -> None:  # type: ignore[type-arg]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(results), figsize=(4.2 * len(results), 6.4), sharex="col",
                             gridspec_kw={"height_ratios": [2.2, 1]})
    for j, (title, case, c) in enumerate(results):
        th = np.degrees(np.arctan(c.a.r_mid_mm / case.depth_mm))
        top, bot = axes[0, j], axes[1, j]
        top.errorbar(th, c.a.irradiance, yerr=3 * c.a.stderr, fmt="o", ms=3, label="photon tracer (±3σ)")
        top.errorbar(th, c.b.irradiance, yerr=3 * c.b.stderr, fmt="x", ms=4, label="Mitsuba 3 volpath (±3σ)")
        top.set_yscale("log")
        top.set_ylabel("Ē per unit power (mm⁻²)")
        top.set_title(title.split(" (")[0].replace(", the paper's", "").replace(", water under air", ", n = 1.33")
                      + f", L = {case.depth_mm:g} mm", fontsize=10)
        top.legend(fontsize=8)
        bot.axhspan(-3, 3, color="0.9")
        bot.plot(th, c.pulls, "o", ms=3)
        bot.axhline(0, color="0.5", lw=0.8)
        bot.set_ylabel("(tracer − Mitsuba)/σ")
        bot.set_xlabel("θ = atan(r/L) (°)")
        bot.set_ylim(-5, 5)
    fig.tight_layout()
    OUT_PNG.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT_PNG, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
