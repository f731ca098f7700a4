"""Preview renderer: time to a target noise (scalar vs LLVM, 256² and 512², before and after denoising),
a gallery of liquids in a glass, and the choices that buy noise per second.

Writes docs/benchmarks/render.md, docs/benchmarks/render_gallery.png (the paper's Fig. 8 liquids and the
demo's media at their own concentration, denoised), docs/benchmarks/render_denoise.png (noisy | denoised)
and docs/benchmarks/render_noise.png (noise against run time).

Time to a target noise.  For the paper's milk in the ``glass`` scene, each Mitsuba variant and image size
renders a ladder of samples per pixel twice with independent seeds.  *Noise* is the rms of the two
images' difference / √2 over the image mean (the real seed-to-seed scatter).  Before denoising it falls
as 1/√t, so the time to a target is t · (noise / target)² from the ladder's last rung; after denoising
(Open Image Denoise on both images) it is interpolated along the ladder in log–log (extrapolated past its
ends, marked so).  The denoised figure is the residual scatter, not the filter's blur: the images show
that.  Each configuration's time is that of its second render (the LLVM variant compiles its kernels in
the first one; they are then cached on disk).

Baselines, measured in the same run at 64² (``--baseline-size``): (a) Mitsuba's default Russian roulette
(rr_depth 5) against ours (none), (b) grey renders per distinct channel against one chromatic render per
phase function, and identical channels rendered once against every channel rendered, and (c) adaptive
sampling against a fixed budget.

    python -m bench.bench_render [--quick]
"""

from __future__ import annotations

import argparse
import io
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench._plots import figure, save

ROOT = Path(__file__).resolve().parent.parent
OUT_DIR = ROOT / "docs" / "benchmarks"

#: Mie phase function of the demo's milk (log-normal fat globules, d ≈ 1 µm, m = 1.098)
MILK_MIE = "mie:d=1.0um,m=1.098,sigma=0.35,nsizes=24"
#: two-lobe HG of the demo's apple juice, per channel
JUICE_2HG = {"R": "2hg:0.92,0.88,-0.25", "G": "2hg:0.90,0.85,-0.3", "B": "2hg:0.88,0.80,-0.3"}


def fig8_media() -> dict[str, dict[str, tuple[Any, float, float]]]:
    """The undiluted liquids of the paper's Fig. 8 (σ in mm⁻¹), with this project's phase functions.

    Milk and wine are the paper's coefficients.  Its apple juice is impossible as printed (blue σs 0.041 >
    σt 0.015 mm⁻¹): read as the two blue entries swapped (σt 0.041, σs 0.015 — the only reading that keeps
    both printed numbers with albedo ≤ 1), with red and green chosen for apple juice's amber (absorption
    rising to the blue, a little haze).
    """
    from phasecat.pipelines.phase import HenyeyGreenstein, parse_phase_spec

    mie = parse_phase_spec(MILK_MIE, channel="G")
    hg = HenyeyGreenstein(0.6)
    juice = {c: parse_phase_spec(spec) for c, spec in JUICE_2HG.items()}
    return {
        "milk": {c: (mie, 0.21, ss) for c, ss in zip("RGB", (0.16, 0.15, 0.15), strict=True)},
        "apple juice": {c: (juice[c], st, ss) for c, st, ss in
                        zip("RGB", (0.011, 0.018, 0.041), (0.010, 0.013, 0.015), strict=True)},
        "wine": {c: (hg, st, ss) for c, st, ss in
                 zip("RGB", (0.015, 0.027, 0.076), (0.015, 0.021, 0.041), strict=True)},
    }


def demo_media() -> dict[str, tuple[dict[str, tuple[Any, float, float]], float]]:
    """The demo's catalogue media at their measured (diluted) σ with their dilution; a red wine; a white milk.

    The demo's milk is rendered grey (its green channel for all three: its channels differ by 15 %, and a
    dense milk costs a render per distinct channel).  The red wine is a clear absorber with σa highest in
    the green; the white milk is what a milk's look needs, albedo 0.999 (one grey render as well).
    """
    from phasecat.pipelines.phase import HenyeyGreenstein, parse_phase_spec

    mie = parse_phase_spec(MILK_MIE, channel="G")
    juice = {c: parse_phase_spec(spec) for c, spec in JUICE_2HG.items()}
    return {
        "demo milk, 1:400 → undiluted": ({c: (mie, 0.0046, 0.0045) for c in "RGB"}, 400.0),
        "demo apple juice, 1:20 → undiluted": (
            {c: (juice[c], st, ss) for c, st, ss in
             zip("RGB", (0.0030, 0.0050, 0.0090), (0.0026, 0.0036, 0.0040), strict=True)}, 20.0),
        "red wine (clear absorber)": (
            {c: (HenyeyGreenstein(0.6), st, 0.002) for c, st in zip("RGB", (0.012, 0.10, 0.07), strict=True)}, 1.0),
        "white milk (albedo 0.999)": ({c: (HenyeyGreenstein(0.9), 0.6, 0.5994) for c in "RGB"}, 1.0),
    }


def media() -> dict[str, dict[str, tuple[Any, float, float]]]:
    """Test media of the baseline sections (dense, absorbing, two-lobe)."""
    from phasecat.pipelines.phase import HenyeyGreenstein, TwoLobeHG

    hg9 = HenyeyGreenstein(0.9)
    juice = TwoLobeHG(0.9, 0.95, -0.3)
    return {
        # σ in mm⁻¹; the glass holds a 40 mm × 40 mm column of liquid
        "milk (dense, g 0.9)": {"R": (hg9, 0.5, 0.4995), "G": (hg9, 0.6, 0.5995), "B": (hg9, 0.7, 0.6995)},
        "wine (absorbing, 3 phase functions)": {
            "R": (HenyeyGreenstein(0.5), 0.01, 0.002),
            "G": (HenyeyGreenstein(0.6), 0.08, 0.002),
            "B": (HenyeyGreenstein(0.7), 0.06, 0.002),
        },
        "juice (two-lobe HG)": {"R": (juice, 0.05, 0.045), "G": (juice, 0.07, 0.05), "B": (juice, 0.2, 0.06)},
    }


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a, dtype=np.float64))))


def use_variant(variant: str) -> None:
    os.environ["PHASECAT_MITSUBA_VARIANT"] = variant


def measure(m: dict[str, Any], *, size: int, spp: int, seeds: tuple[int, int] = (1, 2), **kw: Any) -> dict[str, float]:
    """Two independent renders (not denoised): reported noise, measured noise, seconds (mean of the two)."""
    from phasecat.pipelines.render import render_preview

    c0 = time.process_time()
    outs = [render_preview(m, scene="glass", width=size, height=size, samples=spp, seed=s, denoise=False, **kw)
            for s in seeds]
    cpu = (time.process_time() - c0) / len(seeds)
    mean = float(outs[0].image.mean())
    measured = rms(outs[0].image - outs[1].image) / math.sqrt(2.0) / mean
    secs = sum(o.seconds for o in outs) / 2
    return {
        "spp": outs[0].samples,
        "reported": float(np.mean([o.pixel_rel_noise or 0.0 for o in outs])),
        "measured": measured,
        "seconds": secs,
        "cpu": cpu,
        "efficiency": 1.0 / (measured**2 * cpu),
        "groups": len(outs[0].groups),
    }


def per_channel_baseline(m: dict[str, Any], *, size: int, spp: int, seeds: tuple[int, int] = (1, 2)) -> dict[str, float]:
    """The naive way: each channel rendered on its own with grey coefficients, planes assembled."""
    from phasecat.pipelines.render import render_preview

    imgs, secs = [], 0.0
    c0 = time.process_time()
    for s in seeds:
        img = np.zeros((size, size, 3), dtype=np.float64)
        for i, c in enumerate("RGB"):
            grey = {k: m[c] for k in "RGB"}
            out = render_preview(grey, scene="glass", width=size, height=size, samples=spp, seed=s, denoise=False)
            img[..., i] = out.image[..., i]
            secs += out.seconds
        imgs.append(img)
    secs /= len(seeds)
    cpu = (time.process_time() - c0) / len(seeds)
    measured = rms(imgs[0] - imgs[1]) / math.sqrt(2.0) / float(imgs[0].mean())
    return {"spp": spp, "measured": measured, "seconds": secs, "cpu": cpu, "efficiency": 1.0 / (measured**2 * cpu),
            "groups": 3}


def ladder_point(m: dict[str, Any], *, size: int, spp: int) -> dict[str, float]:
    """Two seeds at ``spp``, denoised: noise before and after, wall and CPU seconds of the second render."""
    from phasecat.pipelines.render import render_preview

    outs, wall, cpu, den, first = [], 0.0, 0.0, 0.0, 0.0
    for seed in (1, 2):
        c0 = time.process_time()
        o = render_preview(m, scene="glass", width=size, height=size, samples=spp, seed=seed, denoise=True)
        cpu, wall, den = time.process_time() - c0, o.seconds, o.denoise_seconds or 0.0
        first = first or wall - den
        outs.append(o)
    mean = float(outs[0].image.mean())
    noisy = rms(outs[0].image - outs[1].image) / math.sqrt(2.0) / mean
    assert outs[0].denoised is not None and outs[1].denoised is not None
    denoised = rms(outs[0].denoised - outs[1].denoised) / math.sqrt(2.0) / mean
    return {"spp": outs[1].samples, "noisy": noisy, "denoised": denoised, "wall": wall - den, "cpu": cpu,
            "denoise_s": den, "first": first}


def time_to_noise(rows: list[dict[str, Any]], target: float) -> tuple[float, float, str]:
    """(seconds without denoising, seconds with, mark) to reach ``target`` noise.

    Noisy: t ∝ noise⁻² from the last rung.  Denoised: log–log interpolation of noise against render time
    (plus the denoiser's time) between the rungs that bracket the target; mark ``"≤"`` when the first
    rung already reaches it, ``"*"`` when extrapolated past the last with its slope, ``"—"`` when the
    denoised noise stopped falling there.
    """
    last = rows[-1]
    t_noisy = last["wall"] * (last["noisy"] / target) ** 2
    den = float(np.mean([r["denoise_s"] for r in rows]))
    t = np.log([r["wall"] for r in rows])
    n = np.log([max(r["denoised"], 1e-9) for r in rows])
    lt = math.log(target)
    if lt >= n[0]:
        return t_noisy, math.exp(t[0]) + den, "≤"
    i = next((j for j in range(len(rows) - 1) if n[j] >= lt >= n[j + 1]), len(rows) - 2)
    mark = "" if n[i] >= lt >= n[i + 1] else "*"
    if i < 0:
        return t_noisy, math.inf, "—"
    slope = (n[i + 1] - n[i]) / (t[i + 1] - t[i])
    if not slope < -1e-3:
        return t_noisy, math.inf, "—"
    return t_noisy, math.exp(t[i] + (lt - n[i]) / slope) + den, mark


def fmt_s(x: float, mark: str = "") -> str:
    if not math.isfinite(x):
        return "—"
    text = f"{x:.0f}" if x >= 100 else f"{x:.1f}" if x >= 1 else f"{x:.2f}"
    return ("≤ " + text) if mark == "≤" else text + ("*" if mark == "*" else "")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_render", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", default="256,512", help="image sides of the variant comparison, pixels")
    parser.add_argument("--ladder", default="4,16", help="samples per pixel of the variant comparison")
    parser.add_argument("--ladder-512", default="4,16", help="the ladder at sides ≥ 512 (slower)")
    parser.add_argument("--targets", default="0.05,0.03", help="target noise levels")
    parser.add_argument("--gallery-size", type=int, default=384)
    parser.add_argument("--gallery-spp", type=int, default=32)
    parser.add_argument("--demo-spp", type=int, default=8, help="samples per pixel of the white milk")
    parser.add_argument("--baseline-size", type=int, default=64, help="image side of the baseline sections")
    parser.add_argument("--quick", action="store_true", help="small run (for a smoke test)")
    parser.add_argument("--out-dir", type=Path, default=OUT_DIR)
    args = parser.parse_args(argv)
    sizes = [int(v) for v in args.sizes.split(",")]
    ladder = [int(v) for v in args.ladder.split(",")]
    ladder_big = [int(v) for v in args.ladder_512.split(",")]
    targets = [float(v) for v in args.targets.split(",")]
    if args.quick:
        sizes, ladder, ladder_big = [64, 96], [2, 8], [2, 8]
        args.gallery_size, args.gallery_spp, args.demo_spp, args.baseline_size = 64, 4, 2, 24
    args.out_dir.mkdir(parents=True, exist_ok=True)

    import mitsuba
    from PIL import Image

    from phasecat.pipelines.render import find_libllvm, render_preview, renderer_name

    t_start = time.perf_counter()
    variants = ["scalar_rgb"] + (["llvm_ad_rgb"] if find_libllvm() is not None else [])
    milk = fig8_media()["milk"]

    # ---- 1. time to a target noise: variant × size, before and after denoising
    study: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for variant in variants:
        use_variant(variant)
        for size in sizes:
            rungs = ladder_big if size >= 512 else ladder
            study[variant, size] = [ladder_point(milk, size=size, spp=n) for n in rungs]
            print(f"bench_render: {variant} {size}²: " + ", ".join(
                f"{r['spp']} spp {r['noisy']:.3g}→{r['denoised']:.3g} in {r['wall']:.1f} s" for r in study[variant, size]),
                flush=True)
    os.environ.pop("PHASECAT_MITSUBA_VARIANT", None)
    best = variants[-1]
    use_variant(best)

    # ---- 2. gallery: liquids that look like themselves on top, the coefficients as given below
    gs = args.gallery_size
    shown: dict[str, Any] = {}
    gallery_rows: list[tuple[str, Any]] = []
    denoise_pair: list[Any] = []
    jobs: list[tuple[str, dict[str, Any], float, int]] = [
        (f"Fig. 8 {name}", m, 1.0, args.gallery_spp) for name, m in fig8_media().items()
    ] + [(name, m, dil, (max(1, args.demo_spp // 2) if dil > 1 else args.demo_spp) if "milk" in name
          else args.gallery_spp) for name, (m, dil) in demo_media().items()]
    for name, m, dilution, spp in jobs:
        out = render_preview(m, scene="glass", width=gs, height=gs, samples=spp, seed=7, concentration=dilution)
        shown[name] = Image.open(io.BytesIO(out.png))
        gallery_rows.append((name, out))
        if name == "Fig. 8 apple juice":
            denoise_pair = [Image.open(io.BytesIO(out.png_noisy)), shown[name]]
        print(f"bench_render: gallery {name}: {out.seconds:.0f} s", flush=True)
    layout = [
        ["white milk (albedo 0.999)", "Fig. 8 apple juice", "red wine (clear absorber)"],
        ["Fig. 8 milk", "Fig. 8 wine", "demo milk, 1:400 → undiluted", "demo apple juice, 1:20 → undiluted"],
    ]
    ts = min(gs, 384)  # shown smaller; render_denoise.png is at full size
    gallery = Image.new("RGB", (ts * 4, ts * 2), (255, 255, 255))
    for row, names in enumerate(layout):
        for col, name in enumerate(names):
            gallery.paste(shown[name].resize((ts, ts), Image.Resampling.LANCZOS), (col * ts, row * ts))
    gallery.save(args.out_dir / "render_gallery.png", optimize=True)
    pair = Image.new("RGB", (gs * 2, gs))
    for i, tile in enumerate(denoise_pair):
        pair.paste(tile, (i * gs, 0))
    pair.save(args.out_dir / "render_denoise.png", optimize=True)

    # ---- 3. baselines at a small size
    bs = args.baseline_size
    all_media = media()
    spp_cmp = 64 if not args.quick else 8
    dense = all_media["milk (dense, g 0.9)"]
    rr = {
        "none (ours)": measure(dense, size=bs, spp=spp_cmp),
        "rr_depth 5 (Mitsuba default)": measure(dense, size=bs, spp=spp_cmp, rr_depth=5),
    }
    juice = all_media["juice (two-lobe HG)"]
    grouping = {
        "one grey render per distinct channel (ours)": measure(juice, size=bs, spp=spp_cmp),
        "one chromatic render per phase function": measure(juice, size=bs, spp=spp_cmp, channel_grouping="phase"),
    }
    grey_milk = {c: dense["G"] for c in "RGB"}
    identical = {
        "identical channels rendered once (ours)": measure(grey_milk, size=bs, spp=spp_cmp),
        "every channel rendered (naive)": per_channel_baseline(grey_milk, size=bs, spp=spp_cmp),
    }
    target = 0.1 if not args.quick else 0.3
    c0 = time.process_time()
    adaptive_out = render_preview(juice, scene="glass", width=bs, height=bs, samples=16, seed=3,
                                  target_rel_noise=target, denoise=False)
    adaptive_cpu = time.process_time() - c0
    fixed = measure(juice, size=bs, spp=adaptive_out.samples)

    # ---- plot: noise against render time, per variant and size
    fig, ax = figure((6.4, 4.4))
    for (variant, size), rows in study.items():
        t = np.array([r["wall"] for r in rows])
        colour = "C0" if variant.startswith("scalar") else "C3"
        mark = "o" if size == sizes[0] else "s"
        ax.loglog(t, [r["noisy"] for r in rows], mark + "-", color=colour, label=f"{variant} {size}², noisy")
        ax.loglog(t + np.array([r["denoise_s"] for r in rows]), [r["denoised"] for r in rows], mark + "--",
                  color=colour, mfc="none", label=f"{variant} {size}², denoised")
    for tgt in targets:
        ax.axhline(tgt, color="grey", lw=0.7, ls=":")
    save(fig, ax, args.out_dir / "render_noise.png", xlabel="wall time of one render, s",
         ylabel="pixel noise / image mean (two seeds)", title="Fig. 8 milk in the glass: noise against time")

    # ---- report
    load_avg = os.getloadavg()
    lines = [
        "## Preview renderer (Mitsuba 3)",
        "",
        f"`python -m bench.bench_render` — Mitsuba {mitsuba.__version__}, volpath max_depth 1024, `glass` scene; "
        f"variants {', '.join(variants)}; {time.perf_counter() - t_start:.0f} s in all. "
        "Previews render the liquid at its own concentration and are denoised with Intel Open Image Denoise "
        "(`pyoidn`, CPU), guided by albedo and normals from Mitsuba's `aov` integrator.",
        "",
        "### Time to a target noise",
        "",
        "The paper's Fig. 8 milk (σt 0.21, σs 0.16/0.15/0.15 mm⁻¹, Mie phase function, two renders: R and",
        "G = B). Noise: rms of the difference of two renders with independent seeds / √2, over the image",
        "mean, before and after denoising each (after: the residual scatter; the filter's blur is not in",
        "it — see the images). Time: wall seconds of one render on this shared 2-vCPU machine, measured",
        "side by side (*first render*: the same with LLVM's kernel compilation, paid once per new scene and",
        "image size in a process); to reach a target the noisy image needs t·(noise/target)² (Monte Carlo), the denoised",
        "one is interpolated along the ladder (≤: the first rung already reaches it; *: extrapolated past the",
        "last; —: the denoised noise stopped falling). Denoising adds the guide render and the filter",
        "(column *denoise s*, included).",
        "",
        "| variant | size | spp | noise | denoised noise | render s | first render s | CPU s | denoise s |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for (variant, size), rows in study.items():
        for r in rows:
            lines.append(f"| {variant} | {size}² | {r['spp']} | {r['noisy']:.4f} | {r['denoised']:.4f} | "
                         f"{r['wall']:.1f} | {r['first']:.1f} | {r['cpu']:.1f} | {r['denoise_s']:.2f} |")
    head = "| variant | size | " + " | ".join(
        f"to {tgt:g} noisy s | to {tgt:g} denoised s" for tgt in targets) + " |"
    lines += ["", head, "| --- | ---: |" + " ---: | ---: |" * len(targets)]
    for (variant, size), rows in study.items():
        cells = []
        for tgt in targets:
            tn, td, ex = time_to_noise(rows, tgt)
            cells += [fmt_s(tn), fmt_s(td, ex)]
        lines.append(f"| {variant} | {size}² | " + " | ".join(cells) + " |")
    if len(variants) == 2:
        speed, ratios = [], []
        for size in sizes:
            a, b = study["scalar_rgb", size], study["llvm_ad_rgb", size]
            ratios += [ra["wall"] / rb["wall"] for ra, rb in zip(a, b, strict=True)]
            speed.append(f"{size}²: " + ", ".join(
                f"{ra['spp']} spp {ra['wall'] / rb['wall']:.2f}×" for ra, rb in zip(a, b, strict=True)))
        lines += ["", "LLVM against scalar, render time ratio at equal samples (> 1: LLVM faster) — "
                  + "; ".join(speed) + "."]
        # the variant `auto` prefers is a per-machine fact: say what this run found, and how to override it
        if max(ratios) < 1.0:
            verdict = ("scalar_rgb was faster in every cell; `auto` prefers llvm_ad_rgb wherever a libLLVM is "
                       "found, so on a machine like this one set `PHASECAT_MITSUBA_VARIANT=scalar_rgb`")
        elif min(ratios) > 1.0:
            verdict = "llvm_ad_rgb was faster in every cell, as `auto` assumes"
        else:
            verdict = "neither variant was faster in every cell (read the ratios above)"
        load = ", ".join(f"{x:.1f}" for x in load_avg)
        lines += ["", f"Load average (1, 5, 15 min) at the end of the run: {load}. In this run {verdict}. Denoising reaches "
                  "the targets several times sooner than more samples do (the two right-hand columns)."]
    lines += [
        "",
        "![noise against render time](render_noise.png)",
        "",
        "### Gallery",
        "",
        f"Rendered {gs}×{gs} with {best}, denoised, shown at {ts}². Top: milk, apple juice and red wine as they",
        "look — a white milk (albedo 0.999), the paper's Fig. 8 apple juice (blue corrected) and a red wine.",
        "Bottom: the coefficients as given — the paper's Fig. 8 milk and wine, and the demo catalogue's milk",
        "and apple juice at their own concentration (σ of the diluted sample × its dilution). Dense media",
        f"(the milks) with fewer samples (white {args.demo_spp}, the demo's {max(1, args.demo_spp // 2)} spp), the others "
        f"{args.gallery_spp}.",
        "",
        "![top: white milk, apple juice, red wine; bottom: Fig. 8 milk and wine, the demo's milk and apple "
        "juice undiluted](render_gallery.png)",
        "",
        "| liquid | σt R, G, B (mm⁻¹, as rendered) | σs R, G, B | spp | noise before denoising | render s | denoise s |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: |",
    ]
    for name, out in gallery_rows:
        st = {c: v for g in out.groups for c, v in g.sigma_t.items()}
        ss = {c: v for g in out.groups for c, v in g.sigma_s.items()}
        lines.append(
            f"| {name} | {', '.join(f'{st[c]:.4g}' for c in 'RGB')} | {', '.join(f'{ss[c]:.4g}' for c in 'RGB')} | "
            f"{out.samples} | {out.pixel_rel_noise or 0:.3f} | {out.seconds - (out.denoise_seconds or 0):.0f} | "
            f"{out.denoise_seconds or 0:.2f} |")
    lines += [
        "",
        "What they look like, and why:",
        "",
        "* **Fig. 8 milk** is a dark grey-beige, not white: at σs/σt = 0.71–0.76 a quarter of the light is",
        "  absorbed at every scattering, and with the Mie phase function's g ≈ 0.97 a path needs ~30",
        "  scatterings to turn round, so little comes back. The **demo's milk** undiluted (σs 1.8 mm⁻¹, albedo",
        "  0.978) is a lighter grey for the same reason: its σa = 0.04 mm⁻¹ undiluted is tens of times real",
        "  milk's. Milk looks white only at albedo ≥ 0.999 (top left).",
        "* **Fig. 8 apple juice** (blue entries corrected, see `fig8_media` in bench/bench_render.py) is a clear",
        "  pale gold, barely hazy: absorption rises from red to blue. The demo's juice undiluted is a",
        "  cloudier orange (σs·L ≈ 2–3 across the glass).",
        "* **Fig. 8 wine** is golden, a white wine: its absorption σt − σs = 0, 0.006, 0.035 mm⁻¹ rises to the",
        "  blue and lets red and green through. A red wine absorbs green most (top right: σa 0.01, 0.10,",
        "  0.07 mm⁻¹).",
        "",
        f"Noisy | denoised ({args.gallery_spp} spp, Fig. 8 apple juice):",
        "",
        "![the same render before and after denoising](render_denoise.png)",
        "",
        "### Baselines",
        "",
        f"At {bs}×{bs} pixels, {best}, not denoised; efficiency = 1 / (noise² · CPU seconds of all threads).",
        "",
        f"**Russian roulette** (dense milk, σs ≈ 0.5–0.7 mm⁻¹, albedo 0.999, {spp_cmp} spp): Mitsuba kills a path",
        "with 5 % probability per step past `rr_depth`; a walk in a dense, almost white liquid needs hundreds",
        "of steps to get out, so the rare survivors carry large weights.",
        "",
        "| Russian roulette | noise | CPU s | efficiency | relative efficiency |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    base_eff = rr["rr_depth 5 (Mitsuba default)"]["efficiency"]
    for name, r in rr.items():
        lines.append(f"| {name} | {r['measured']:.4f} | {r['cpu']:.2f} | {r['efficiency']:.3g} | "
                     f"{r['efficiency'] / base_eff:.2f}× |")
    lines += [
        "",
        f"**Channels** ({spp_cmp} spp): `tabphase` is monochrome, so every distinct channel needs its own",
        "render. Channels that share the phase function but not σt, σs could share a render with chromatic",
        "coefficients (juice, `channel_grouping=\"phase\"`); Mitsuba's chromatic media cost more per sample and",
        "are noisier, so grey renders per channel win. Identical channels (a grey milk) are rendered once.",
        "",
        "| case | channels | renders | noise | CPU s | efficiency | relative efficiency |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for case, table in (("juice", grouping), ("grey milk", identical)):
        base_eff = list(table.values())[-1]["efficiency"]
        for name, r in table.items():
            lines.append(f"| {case} | {name} | {r['groups']:.0f} | {r['measured']:.4f} | {r['cpu']:.2f} | "
                         f"{r['efficiency']:.3g} | {r['efficiency'] / base_eff:.2f}× |")
    lines += [
        "",
        f"**Adaptive samples** (juice, target pixel noise {target}): started at 16 spp, stopped at "
        f"{adaptive_out.samples} spp in {adaptive_out.passes} passes, reported noise "
        f"{adaptive_out.rel_noise:.4f} (converged: {adaptive_out.converged}), {adaptive_cpu:.2f} CPU s; "
        f"a fixed render with that many samples measures {fixed['measured']:.4f} "
        f"in {fixed['cpu']:.2f} CPU s. Checks along the way (spp → noise): "
        + ", ".join(f"{s} → {n:.3f}" for s, n in adaptive_out.history)
        + ".",
        "",
        f"Renderer string: {renderer_name(1024)}.",
        "",
    ]
    (args.out_dir / "render.md").write_text("\n".join(lines), encoding="utf-8")
    print(f"bench_render: wrote {args.out_dir / 'render.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
