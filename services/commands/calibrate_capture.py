"""``phasecat calibrate coefficients`` and ``phasecat calibrate bracket``: what a rig measures before its
first sample — σt and σs of a medium against a clear reference, and the exposure bracket from a test shot.

Both print a short human summary (``--json`` for the machine-readable form) and refuse bad input in one
line (exit status 2).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from ._argtypes import CHANNELS, channels, numbers


def _exposure(text: str) -> float:
    vals = numbers(text, "exposure")
    if len(vals) != 1 or not vals[0] > 0:
        raise argparse.ArgumentTypeError(f"an exposure time is one positive number of seconds (1/50, 0.02), got {text!r}")
    return vals[0]


def register(sub: Any) -> None:
    """Add the two steps to ``phasecat calibrate``'s sub-parsers."""
    c = sub.add_parser("coefficients", help="σt and σs per channel: sample frames against a clear-water reference")
    c.add_argument("frames", nargs="+", metavar="SAMPLE_FRAME", help="frames of one capture of the sample (a bracket)")
    c.add_argument("--reference", nargs="+", required=True, metavar="REF_FRAME",
                   help="frames of clear water (or the empty cell), same camera settings and beam power")
    c.add_argument("--depth-mm", type=float, default=None, help="liquid depth L, mm (default: the calibration's)")
    c.add_argument("--calibration", default=None, help="the rig's calibration (YAML/JSON)")
    c.add_argument("--pixel-pitch-mm", type=float, default=None, help="pixel size on the screen, mm (without --calibration)")
    c.add_argument("--beam-radius-mm", type=float, default=None, help="beam radius, mm (default: the calibration's, else 0.5)")
    c.add_argument("--flat", default=None, help="flat field")
    c.add_argument("--dark", default=None, help="dark frame")
    c.add_argument("--channels", type=channels, default=list(CHANNELS), help="channels to measure")
    c.add_argument("--json", action="store_true", help="machine-readable output")
    c.set_defaults(func=run_coefficients)

    b = sub.add_parser("bracket", help="an exposure bracket from a RAW test shot of the sample")
    b.add_argument("shots", nargs="+", metavar="TEST_SHOT",
                   help="a RAW frame of the sample with the beam on (or a short and a long one)")
    b.add_argument("--exposure", type=_exposure, default=None,
                   help="the shot's exposure time, s (when the file lacks it; one shot only)")
    b.add_argument("--theta-max-deg", type=float, default=None,
                   help="widest scattering angle wanted, ° (needs --depth-mm and --pixel-pitch-mm)")
    b.add_argument("--radius-px", type=float, default=None,
                   help="widest radius wanted, px about the spot (default: the largest circle in the frame)")
    b.add_argument("--depth-mm", type=float, default=None, help="liquid depth L, mm")
    b.add_argument("--pixel-pitch-mm", type=float, default=None, help="pixel size on the screen, mm")
    b.add_argument("--spot-fraction", type=float, default=0.5,
                   help="the spot's peak in the shortest frame, fraction of the RAW range (0.5)")
    b.add_argument("--halo-fraction", type=float, default=0.02,
                   help="the level at the widest radius in the longest frame, fraction of the RAW range (0.02)")
    b.add_argument("--max-step", type=float, default=10.0, help="largest ratio between neighbouring exposures (10)")
    b.add_argument("--json", action="store_true", help="machine-readable output")
    b.set_defaults(func=run_bracket)


def _rig(args: argparse.Namespace) -> Any:
    """The rig calibration from ``--calibration`` and/or the options (depth, pitch, beam radius)."""
    # lazy: the schemas (pydantic, NumPy): slow to import, not needed for --help
    from pydantic import ValidationError

    from phasecat.schemas import RigCalibration

    from ._calfile import load_calibration_dict

    base: dict[str, Any] = load_calibration_dict(args.calibration) if args.calibration else {"rig_id": "rig"}
    for key, value in (("depth_mm", args.depth_mm), ("pixel_pitch_mm", args.pixel_pitch_mm),
                       ("beam_radius_mm", args.beam_radius_mm)):
        if value is not None:
            base[key] = value
    if "depth_mm" not in base:
        raise ValueError("--depth-mm is required (the liquid depth L the beam crosses, mm)")
    if "pixel_pitch_mm" not in base:
        raise ValueError("--pixel-pitch-mm or --calibration is required (where the samples lie on the screen)")
    base.setdefault("beam_radius_mm", 0.5)
    try:
        return RigCalibration.model_validate(base)
    except ValidationError as exc:
        err = exc.errors()[0]
        field = ".".join(str(p) for p in err["loc"])
        raise ValueError(f"{field} = {err.get('input')!r}: {err['msg']}") from None


def _missing(paths: list[str], role: str) -> None:
    for f in paths:
        if not Path(f).is_file():
            raise FileNotFoundError(f"{role} not found: {f!r}")


def run_coefficients(args: argparse.Namespace) -> int:
    # lazy: the science modules (NumPy, SciPy): slow to import, not needed for --help
    from phasecat.pipelines.calibration.coefficients import measure_coefficients

    _missing(list(args.frames), "sample frame")
    _missing(list(args.reference), "reference frame")
    cal = _rig(args)
    m = measure_coefficients(list(args.frames), reference=list(args.reference), calibration=cal,
                             channels=args.channels, flat=args.flat, dark=args.dark)
    for line in m.warnings:
        print(f"phasecat calibrate coefficients: warning: {line}", file=sys.stderr)
    if args.json:
        json.dump(m.as_dict(), sys.stdout, indent=1, ensure_ascii=False)
        sys.stdout.write("\n")
        return 0
    print(f"coefficients at L = {m.depth_mm:g} mm ({len(args.frames)} sample, {len(args.reference)} reference frames)")
    for c in m.channels:
        print(f"  {c.channel}  σt = {c.sigma_t:.5g} ± {c.sigma_t_std:.2g} mm⁻¹   σs = {c.sigma_s:.5g} ± "
              f"{c.sigma_s_std:.2g} mm⁻¹   albedo {c.albedo:.3f} ± {c.albedo_std:.3f}   σt·L = {c.optical_depth:.3g}")
    print(f"for extract: --sigma-t {m.option('sigma_t')} --sigma-s {m.option('sigma_s')}")
    return 0


def run_bracket(args: argparse.Namespace) -> int:
    # lazy: the science modules (NumPy, SciPy, LibRaw): slow to import, not needed for --help
    from phasecat.pipelines.calibration.exposure import propose_bracket, shutter_label

    _missing(list(args.shots), "test shot")
    p = propose_bracket(list(args.shots), exposure_time_s=args.exposure, radius_px=args.radius_px,
                        theta_max_deg=args.theta_max_deg, depth_mm=args.depth_mm, pixel_pitch_mm=args.pixel_pitch_mm,
                        spot_fraction=args.spot_fraction, halo_fraction=args.halo_fraction, max_step=args.max_step)
    for line in p.warnings:
        print(f"phasecat calibrate bracket: warning: {line}", file=sys.stderr)
    if args.json:
        json.dump(p.as_dict(), sys.stdout, indent=1, ensure_ascii=False)
        sys.stdout.write("\n")
        return 0
    where = f"r = {p.radius_px:.0f} px" + (f", θ = {p.theta_deg:.1f}°" if p.theta_deg is not None else "")
    shots = ", ".join(f"{Path(f).name}" for f in args.shots)
    times = ", ".join(shutter_label(t) for t in p.test_exposures_s)
    print(f"test shot{'s' if len(args.shots) > 1 else ''} {shots} ({times} s); RAW black {p.black_level:g}, "
          f"white {p.white_level:g} DN")
    print(f"  spot peak     {p.spot_peak_dn:.0f} DN above black" + (" (saturated)" if p.spot_saturated else "")
          + f"; {100 * p.spot_fraction_shortest:.0f} % of the range in the shortest frame")
    print(f"  widest ring   {where}: {p.halo_dn:.3g} ± {p.halo_std_dn:.2g} DN"
          + ("" if p.halo_detected else " (not above the noise)")
          + f"; {100 * p.halo_fraction_longest:.2g} % of the range in the longest frame")
    print(f"bracket ({len(p.exposures_s)} frames): --exposures {p.option}")
    return 0
