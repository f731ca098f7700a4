"""``make demo``: a whole synthetic measurement campaign on one machine, no servers.

Two media — a milk-like Mie suspension and a juice-like medium with a two-lobe HG phase function per
channel — are photographed by a simulated rig (DNG exposure brackets with a dark frame), and the truth
curves are drawn.  Everything lands in ``--out`` (default ``demo-output/``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipelines import phase as phase_models
from pipelines.plotting import Curve, plot_phase_functions
from pipelines.synth import synthesize_campaign_frame, write_frame_set

CHANNELS = ("R", "G", "B")


@dataclass(frozen=True)
class DemoMedium:
    slug: str
    name: str
    phase: dict[str, str]  # channel → phase spec
    sigma_t: tuple[float, float, float]  # mm⁻¹ per R, G, B
    sigma_s: tuple[float, float, float]
    description: str


#: Diluted so that σt·L stays well below 1 at L = 50 mm, as the method requires.
DEMO_MEDIA: tuple[DemoMedium, ...] = (
    DemoMedium(
        slug="milk-diluted",
        name="Milk, diluted 1:400",
        # Fat globules: log-normal diameters around 1 µm, relative index 1.46/1.33.
        phase={c: "mie:d=1.0um,m=1.098,sigma=0.35,nsizes=24" for c in CHANNELS},
        sigma_t=(0.0040, 0.0046, 0.0054),
        sigma_s=(0.0039, 0.0045, 0.0053),
        description="Milk-like Mie suspension (log-normal fat globules, d ≈ 1 µm, m = 1.098)",
    ),
    DemoMedium(
        slug="apple-juice-diluted",
        name="Apple juice, diluted 1:20",
        phase={"R": "2hg:0.92,0.88,-0.25", "G": "2hg:0.90,0.85,-0.3", "B": "2hg:0.88,0.80,-0.3"},
        sigma_t=(0.0030, 0.0050, 0.0090),
        sigma_s=(0.0026, 0.0036, 0.0040),
        description="Juice-like medium: two-lobe Henyey–Greenstein per channel",
    ),
)

RIG = {"rig_id": "demo-rig-1", "depth_mm": 50.0, "pixel_pitch_mm": 0.1, "size": (1200, 800)}
EXPOSURES_S = (1 / 400, 1 / 50, 1 / 8)


def synthesise(out: Path, media: tuple[DemoMedium, ...] = DEMO_MEDIA, *, seed: int = 7) -> dict[str, Any]:
    """Write one bracketed capture per medium; return slug → written files and truth."""
    written: dict[str, Any] = {}
    for k, m in enumerate(media):
        t0 = time.perf_counter()
        frame_set = synthesize_campaign_frame(
            phase=m.phase,
            depth_mm=RIG["depth_mm"],
            sigma_t=m.sigma_t,
            sigma_s=m.sigma_s,
            pixel_pitch_mm=RIG["pixel_pitch_mm"],
            size=RIG["size"],
            # Off-centre, sub-pixel: extraction must find the beam itself.
            center_px=(583.3 + 17 * k, 407.6 - 11 * k),
            exposures_s=EXPOSURES_S,
            seed=seed + k,
            dark=True,
            rig_id=RIG["rig_id"],
            medium_slug=m.slug,
        )
        files = write_frame_set(out / "frames" / m.slug / f"{m.slug}.dng", frame_set)
        written[m.slug] = {"files": files, "truth": frame_set.truth, "seconds": time.perf_counter() - t0}
        print(f"  synthesised {m.slug}: {len(files.frames)} exposures + dark in {written[m.slug]['seconds']:.1f} s")
    return written


def truth_models(m: DemoMedium) -> dict[str, Any]:
    return {c: phase_models.parse_phase_spec(spec, channel=c) for c, spec in m.phase.items()}


def plot_truth(out: Path, media: tuple[DemoMedium, ...] = DEMO_MEDIA) -> list[Path]:
    paths = []
    for m in media:
        curves = []
        for c, model in truth_models(m).items():
            theta = phase_models.phase_grid(g=min(model.mean_cosine(), 0.99), n=721)
            curves.append(Curve(f"{c} truth (g = {model.mean_cosine():.3f})", theta, model.pdf(theta), channel=c))
        paths.append(plot_phase_functions(curves, out / f"truth_{m.slug}.png", title=f"{m.name}: true p(θ)"))
    return paths


def truth_table(media: tuple[DemoMedium, ...] = DEMO_MEDIA) -> str:
    """A Markdown table of the truth: g and p at a few angles per channel."""
    angles_deg = (0.0, 5.0, 10.0, 20.0, 40.0, 90.0, 180.0)
    head = "| medium | ch | σt mm⁻¹ | σs mm⁻¹ | σt·L | g | " + " | ".join(f"p({a:g}°)" for a in angles_deg) + " |"
    rows = [head, "|" + "---|" * (6 + len(angles_deg))]
    for m in media:
        for i, (c, model) in enumerate(truth_models(m).items()):
            p = model.pdf(np.radians(angles_deg))
            rows.append(
                f"| {m.slug} | {c} | {m.sigma_t[i]:.4f} | {m.sigma_s[i]:.4f} | {m.sigma_t[i] * RIG['depth_mm']:.3f} | "
                f"{model.mean_cosine():.4f} | " + " | ".join(f"{v:.3g}" for v in p) + " |"
            )
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.demo", description=__doc__)
    parser.add_argument("--out", default="demo-output", help="output folder")
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()

    print("1/2 synthesising RAW frames (DNG brackets + dark frames)…")
    written = synthesise(out, seed=args.seed)
    print("2/2 drawing the true phase functions…")
    plots = plot_truth(out)
    table = truth_table()
    (out / "truth.md").write_text(table + "\n", encoding="utf-8")
    summary = {
        "media": [m.slug for m in DEMO_MEDIA],
        "frames": {slug: [str(p) for p in w["files"].frames] for slug, w in written.items()},
        "truth_plots": [str(p) for p in plots],
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    print()
    print(table)
    print(f"\ndemo finished in {time.perf_counter() - started:.0f} s; see {out}/ (truth_*.png, summary.json)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
