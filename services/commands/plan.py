"""Plan a measurement of a dense medium: which liquid depth, dilution and number of captures measure
the phase function out to a wanted angle.

For each design (every combination of --depths, --dilutions and capture counts) the command predicts
per annulus of the screen the single scattering (exact forward model), the multiple scattering (the
photon tracer, a modest photon count) and the data noise of the exposure bracket (the synthetic
sensor), and from them the measured range by the extraction's own rule: a bin counts while its single
scattering is at least 3× its total noise (data, the model's Monte Carlo noise, 1 % of the multiple
scattering) over a window of neighbouring bins.  It recommends the design that reaches --theta-max-deg
at --accuracy with the fewest captures, or says what would.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from ._argtypes import numbers
from ._output import check_output_path, write_with_plot
from ._progress import StageBars


def _positive_numbers(name: str) -> Any:
    def parse(text: str) -> list[float]:
        vals = numbers(text, name)
        if not vals or any(v <= 0 for v in vals):
            raise argparse.ArgumentTypeError(f"{name}: expected positive numbers separated by commas, got {text!r}")
        return vals
    return parse


def _captures(text: str) -> list[int]:
    vals = numbers(text, "--captures")
    if not vals or any(v < 1 or v != int(v) for v in vals):
        raise argparse.ArgumentTypeError(f"--captures: expected whole numbers ≥ 1 separated by commas, got {text!r}")
    return [int(v) for v in vals]


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("plan", description=__doc__,
                              help="plan depth, dilution and captures for a dense medium (predicted measured range)")
    p.add_argument("--sigma-t", type=float, required=True, help="extinction σt of the undiluted medium, mm⁻¹")
    p.add_argument("--sigma-s", type=float, required=True, help="scattering σs of the undiluted medium, mm⁻¹")
    p.add_argument("--phase", default="hg:0.9", help="phase function: hg:G | 2hg:W,G1,G2 | table:FILE | mie:…")
    p.add_argument("--depth-mm", type=float, required=True, help="the rig's liquid depth L, mm")
    p.add_argument("--screen-radius-mm", type=float, required=True, help="radius of the usable screen, mm")
    p.add_argument("--pixel-pitch-mm", type=float, required=True, help="pixel size on the screen, mm")
    p.add_argument("--beam-radius-mm", type=float, default=0.5, help="beam disc radius, mm")
    p.add_argument("--theta-max-deg", type=float, default=None, help="angle the measured range must reach, degrees")
    p.add_argument("--accuracy", type=float, default=None,
                   help="largest relative σ of p wanted up to that angle (default 1/3, the extraction's rule)")
    p.add_argument("--dilutions", type=_positive_numbers("--dilutions"), default=[1.0, 2.0, 4.0],
                   help="dilutions to consider (comma list; 2: half the concentration)")
    p.add_argument("--depths", type=_positive_numbers("--depths"), default=None,
                   help="liquid depths to consider, mm (comma list; default: --depth-mm)")
    p.add_argument("--captures", type=_captures, default=[1, 2, 4, 8], help="capture counts to consider")
    p.add_argument("--exposures", type=_positive_numbers("--exposures"), default=None,
                   help="one capture's bracket, times relative to the longest (default: automatic)")
    p.add_argument("--gain-e-per-dn", type=float, default=3.0, help="sensor conversion gain, e⁻/DN")
    p.add_argument("--read-noise-dn", type=float, default=2.0, help="sensor read noise, DN rms")
    p.add_argument("--white-level", type=int, default=16383, help="sensor white level, DN")
    p.add_argument("--photons", type=int, default=400_000, help="photons traced per medium for the multiple scattering")
    p.add_argument("--seed", type=int, default=1, help="seed of the photon tracer")
    p.add_argument("--json", action="store_true", help="print the plan as JSON on stdout")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--plot", default=None, metavar="OUT.png", help="also draw the predicted σ(θ) per design (PNG)")
    p.set_defaults(func=run)


def _summary(plan: Any) -> str:
    lines = []
    for pr in plan.designs:
        d, (lo, hi) = pr.design, pr.predicted_measured_deg
        mark = "*" if pr is plan.recommended else " "
        lines.append(f"{mark} L {d.depth_mm:6.1f} mm  dilution {d.dilution:4g}×  {d.captures:2d} capture(s)  "
                     f"σt·L {pr.tau:6.3f}  measured {lo:5.1f}°–{hi:5.1f}°  (ends: {pr.limit.replace('_', ' ')})"
                     + (f"  σ/p ≤ {plan.accuracy_wanted:g} to {pr.reach_deg:.1f}°" if pr.reach_deg < hi - 1e-9 else ""))
    head = "recommended: " if plan.recommended is not None else ""
    return "\n".join(lines + [head + plan.advice])


def run(args: argparse.Namespace) -> int:
    # lazy: NumPy, the forward model and the photon tracer are slow to import, not needed for --help
    from phasecat.pipelines.plan import plan_measurement, plot_plan

    check_output_path(args.plot, option="--plot")
    if args.plot is not None and not str(args.plot).lower().endswith(".png"):
        raise ValueError(f"--plot {args.plot!r}: the plot is a PNG; name it OUT.png")
    bars = StageBars(not args.no_progress)
    try:
        plan = _plan(args, plan_measurement, lambda done, total: bars.step("media predicted", done, total, "medium"))
    finally:
        bars.close()  # before any message that follows (an error, "interrupted")

    def write() -> None:
        if args.json:
            sys.stdout.write(json.dumps(plan.to_dict(), indent=1) + "\n")
        else:
            print(_summary(plan))

    write_with_plot(write, args.plot, lambda path: plot_plan(plan, path))
    return 0


def _plan(args: argparse.Namespace, plan_measurement: Any, progress: Any) -> Any:
    return plan_measurement(
        sigma_t=args.sigma_t, sigma_s=args.sigma_s, phase=args.phase, depth_mm=args.depth_mm,
        screen_radius_mm=args.screen_radius_mm, pixel_pitch_mm=args.pixel_pitch_mm,
        beam_radius_mm=args.beam_radius_mm, e_per_dn=args.gain_e_per_dn, read_noise_dn=args.read_noise_dn,
        white_level=args.white_level, exposures=args.exposures, dilutions=args.dilutions, depths=args.depths,
        captures=args.captures, theta_wanted_deg=args.theta_max_deg, accuracy_wanted=args.accuracy,
        photons=args.photons, seed=args.seed, progress=progress,
    )
