"""Simulate what the rig camera records for a medium with known phase function and coefficients.

The single-scattering halo plus the unscattered spot on the screen, sampled on a Bayer sensor with
shot and read noise, black level and 14-bit clipping. Writes one DNG per exposure (NAME.dng, or
NAME_e0.dng, NAME_e1.dng… for a bracket) and NAME.json with the truth.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from ._argtypes import center, coefficients, numbers, size_type
from ._output import check_output_path
from ._progress import StageBars


def _exposures(text: str) -> list[float]:
    values = numbers(text, "exposures")
    if not values or any(v <= 0 for v in values):
        raise argparse.ArgumentTypeError(f"exposure times must be positive seconds (e.g. 1/100,1/25), got {text!r}")
    return values


#: LibRaw refuses smaller frames.
_size = size_type(minimum=22, maximum=100_000, example="1200x800", why=" (LibRaw's minimum is 22)")


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("synth-frame", description=__doc__,
                              help="simulate camera frames (DNG) of a medium with a known phase function")
    p.add_argument("--phase", default=None,
                   help="phase function: hg:G | 2hg:W,G1,G2 | mie:… (per channel at 600/540/460 nm) | table:FILE")
    p.add_argument("--depth-mm", type=float, default=None, help="liquid depth L, mm")
    p.add_argument("--sigma-t", type=coefficients, default=None, help="extinction σt, mm⁻¹: R[,G,B]")
    p.add_argument("--sigma-s", type=coefficients, default=None, help="scattering σs, mm⁻¹: R[,G,B]")
    p.add_argument("--pixel-pitch-mm", type=float, default=None,
                   help="pixel size on the screen, mm (default 0.1; with --chessboard and no camera file: the pitch "
                   "at which the board fills 85%% of the frame)")
    p.add_argument("--size", type=_size, default=(1200, 800), help="sensor WIDTHxHEIGHT in samples")
    p.add_argument("--center", type=center, default=None, help="beam centre X,Y in pixels (default: frame centre)")
    p.add_argument("--exposures", type=_exposures, default=[1 / 25], help="exposure times, s, e.g. 1/100,1/25")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed → identical frames)")
    p.add_argument("--beam-radius-mm", type=float, default=0.5, help="beam radius, mm (disc, or Gaussian 1/e²)")
    p.add_argument("--beam-profile", choices=("disc", "gaussian"), default="disc", help="spot shape")
    p.add_argument("--power", type=float, default=1.0, help="beam power P0 (arbitrary unit)")
    p.add_argument("--gain", type=float, default=None,
                   help="DN per unit irradiance·s; default: the halo next to the spot at half scale in the "
                   "longest exposure (pass it to compare frames of one rig)")
    p.add_argument("--e-per-dn", type=float, default=3.0, help="conversion gain, e⁻/DN (shot noise)")
    p.add_argument("--read-noise", type=float, default=2.0, help="read noise, DN rms")
    p.add_argument("--black-level", type=int, default=512, help="black level, DN")
    p.add_argument("--white-level", type=int, default=16383, help="white (clipping) level, DN")
    p.add_argument("--cfa-pattern", default="RGGB", choices=("RGGB", "BGGR", "GRBG", "GBRG"), help="Bayer pattern")
    p.add_argument("--dark", action="store_true", help="also write one dark frame per exposure")
    p.add_argument("--dark-current", type=float, default=0.0, help="dark current, DN/s")
    p.add_argument("--orders", choices=("auto", "all", "single"), default="auto",
                   help="scattering orders in the halo: exact single scattering plus, with 'all' (or 'auto' "
                   "unless it is below 1%% of single scattering), multiple scattering from the photon tracer")
    p.add_argument("--ms-photons", type=lambda t: int(float(t)), default=4_000_000,
                   help="photons traced for the multiple-scattering part of the halo")
    p.add_argument("--camera", default=None,
                   help="see the screen through a camera: key=value pairs distance=MM,tilt=DEG,azimuth=DEG,"
                   "distortion=REL (−0.03: 3%% barrel at the corners),k2ratio=R,p1=P,p2=P,offset=X:Y,vignetting=cos4|none "
                   "(pitch and size from --pixel-pitch-mm and --size), or a calibration file whose mapping is the camera")
    p.add_argument("--screen-response", default=None,
                   help="diffuser angular response T(θ): 1-0.3sin2 | cos:N | table:FILE (θ in degrees, T) | calibration file")
    p.add_argument("--beam-center-mm", type=center, default=None,
                   help="with --camera: where the beam meets the screen, X,Y in mm (default: on the camera's axis)")
    p.add_argument("--chessboard", default=None, metavar="COLSxROWS",
                   help="render the geometry-calibration image instead: a chessboard with these inner corners "
                   "lying on the screen (no medium needed)")
    p.add_argument("--square-mm", type=float, default=15.0, help="with --chessboard: square size, mm")
    p.add_argument("--board-angle-deg", type=float, default=1.5, help="with --chessboard: rotation on the screen, °")
    p.add_argument("--board-offset-mm", type=center, default=None,
                   help="with --chessboard: position X,Y (mm) of its first inner corner (default: centred)")
    p.add_argument("--flat", action="store_true",
                   help="also write a flat field through the same camera (NAME_flat.dng)")
    p.add_argument("--out", required=True, metavar="NAME.dng",
                   help="output file NAME.dng, not a folder: a bracket becomes NAME_e0.dng, NAME_e1.dng…, darks "
                   "NAME_dark*.dng, the flat NAME_flat.dng, the truth NAME.json, all next to it")
    p.add_argument("--json", action="store_true",
                   help="print what was written (files, exposures, gain, beam centre, saturation) as JSON on stdout")
    p.add_argument("--no-progress", action="store_true", help="no progress bars on stderr")
    p.set_defaults(func=run)


def _flat_path(out: str) -> Any:
    target = Path(out)
    return target.with_name(f"{target.stem}_flat.dng")


def check_dng_out(out: str) -> None:
    """``--out`` is a file ``NAME.dng`` (the other files are named after it): a folder is refused."""
    check_output_path(out, option="--out")
    if Path(out).suffix.lower() != ".dng":
        raise ValueError(f"--out {out!r} is not a NAME.dng file name (the frames are written as NAME.dng, "
                         "NAME_e0.dng…, the truth as NAME.json)")


def run(args: argparse.Namespace) -> int:
    # lazy: the science modules (NumPy, SciPy): slow to import, not needed for --help
    from phasecat.pipelines.synth import write_frame_set

    check_dng_out(args.out)
    if args.pixel_pitch_mm is None:
        args.pixel_pitch_mm = 0.1
        if args.chessboard is not None:
            # lazy: the science modules (NumPy, SciPy): slow to import, not needed for --help
            from phasecat.pipelines.calibration.geometry import parse_pattern

            cols, rows = parse_pattern(args.chessboard)
            # board with its one-square white margin: (cols + 3) × (rows + 3) squares
            args.pixel_pitch_mm = max((cols + 3) * args.square_mm / (0.85 * args.size[0]),
                                      (rows + 3) * args.square_mm / (0.85 * args.size[1]))
    if not (args.pixel_pitch_mm > 0):
        raise ValueError(f"--pixel-pitch-mm must be positive, got {args.pixel_pitch_mm!r}")
    camera = None
    if args.camera is not None or args.chessboard is not None:
        # lazy: the science modules (NumPy, SciPy): slow to import, not needed for --help
        from phasecat.pipelines.calibration import PinholeCamera, parse_camera

        camera = (parse_camera(args.camera, width=args.size[0], height=args.size[1], pitch_mm=args.pixel_pitch_mm)
                  if args.camera else PinholeCamera(width=args.size[0], height=args.size[1],
                                                    pitch_mm=args.pixel_pitch_mm, vignetting="none"))
    if args.chessboard is not None:
        return _run_chessboard(args, camera)
    bars = StageBars(not args.no_progress)
    missing = [flag for flag, v in (("--phase", args.phase), ("--depth-mm", args.depth_mm),
                                    ("--sigma-t", args.sigma_t), ("--sigma-s", args.sigma_s)) if v is None]
    if missing:
        raise ValueError(f"{', '.join(missing)} required (unless --chessboard)")
    try:
        frame_set = _synthesize(args, camera, bars)
    finally:
        bars.close()  # before any message that follows (an error, "interrupted")
    written = write_frame_set(args.out, frame_set)
    flat = _write_flat(args, camera, frame_set.sensor) if args.flat else None
    truth = frame_set.truth
    summary = {
        "frames": [str(p) for p in written.frames],
        "darks": [str(p) for p in written.darks],
        "sidecar": str(written.sidecar),
        "exposures_s": frame_set.exposure_times_s,
        "gain": frame_set.sensor.gain,
        "beam_center_px": truth["geometry"]["beam_center_px"],
        "saturated_fraction": truth["saturated_fraction"],
    }
    if flat is not None:
        summary["flat"] = str(flat)
    if args.json:
        json.dump(summary, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        print(summary_text(summary, truth))
    return 0


def _synthesize(args: argparse.Namespace, camera: Any, bars: StageBars) -> Any:
    # lazy: the science modules (NumPy, SciPy): slow to import, not needed for --help
    from phasecat.pipelines.synth import synthesize_campaign_frame

    return synthesize_campaign_frame(
        phase=args.phase,
        depth_mm=args.depth_mm,
        sigma_t=args.sigma_t,
        sigma_s=args.sigma_s,
        pixel_pitch_mm=args.pixel_pitch_mm,
        size=args.size,
        center_px=args.center,
        exposures_s=args.exposures,
        seed=args.seed,
        beam_radius_mm=args.beam_radius_mm,
        beam_profile=args.beam_profile,
        power=args.power,
        gain=args.gain,
        e_per_dn=args.e_per_dn,
        read_noise_dn=args.read_noise,
        black_level=args.black_level,
        white_level=args.white_level,
        dark=args.dark,
        dark_current_dn_per_s=args.dark_current,
        cfa_pattern=args.cfa_pattern,
        orders=args.orders,
        ms_photons=args.ms_photons,
        camera=camera,
        screen_response=args.screen_response,
        beam_center_mm=args.beam_center_mm,
        progress=bars,
    )


def _seconds(t: float) -> str:
    """An exposure time as a photographer writes it: 1/100 s, 0.3 s, 2 s."""
    if 0 < t < 1 and abs(1 / t - round(1 / t)) < 1e-6 * (1 / t):
        return f"1/{round(1 / t)} s"
    return f"{t:g} s"


def summary_text(summary: dict[str, Any], truth: dict[str, Any]) -> str:
    """What synth-frame wrote, for a person: the files, the exposures, the truth per channel, the sensor."""
    frames = summary["frames"]
    shown = ", ".join(frames) if len(frames) <= 3 else f"{frames[0]} … {frames[-1]}"
    lines = [f"wrote {len(frames)} frame(s): {shown}; truth in {summary['sidecar']}"]
    extra = [f"{len(summary.get('darks') or [])} dark(s)"] if summary.get("darks") else []
    if summary.get("flat"):
        extra.append(f"flat {summary['flat']}")
    if extra:
        lines.append("  also " + ", ".join(extra))
    sat = ", ".join(f"{f:.2%}" for f in summary["saturated_fraction"])
    lines.append(f"  exposures {', '.join(_seconds(t) for t in summary['exposures_s'])} (saturated {sat}); "
                 f"gain {summary['gain']:.4g} DN per unit irradiance·s")
    geo = truth["geometry"]
    cx, cy = summary["beam_center_px"]
    lines.append(f"  {geo['width']}x{geo['height']} samples, {geo['pixel_pitch_mm']:g} mm pitch, "
                 f"L = {geo['depth_mm']:g} mm, beam centre ({cx:.1f}, {cy:.1f}) px; halo: {truth['profile']['source']}")
    for c in truth["channels"]:
        co = truth["coefficients"][c]
        lines.append(f"  {c}: truth g = {truth['phase'][c]['g']:.4f} ({truth['phase_spec'][c]}), "
                     f"σt = {co['sigma_t']:g}, σs = {co['sigma_s']:g} mm⁻¹")
    return "\n".join(lines)


def _write_flat(args: argparse.Namespace, camera: Any, sensor: Any) -> Any:
    # lazy: the science modules (NumPy, SciPy): slow to import, not needed for --help
    from phasecat.pipelines.calibration import PinholeCamera
    from phasecat.pipelines.synth import synthesize_flat_frame, write_dng

    cam = camera or PinholeCamera(width=args.size[0], height=args.size[1], pitch_mm=args.pixel_pitch_mm,
                                  vignetting="none")
    path = _flat_path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    frame = synthesize_flat_frame(cam, frames=8, seed=args.seed, e_per_dn=args.e_per_dn, read_noise_dn=args.read_noise,
                                  black_level=args.black_level, white_level=args.white_level,
                                  cfa_pattern=args.cfa_pattern)
    write_dng(path, frame, cfa_pattern=args.cfa_pattern, black_level=sensor.black_levels(),
              white_level=args.white_level, exposure_time_s=1 / 25, camera_model=sensor.camera_model)
    return path


def _run_chessboard(args: argparse.Namespace, camera: Any) -> int:
    # lazy: the science modules (NumPy, SciPy): slow to import, not needed for --help
    from phasecat.pipelines.calibration.geometry import parse_pattern
    from phasecat.pipelines.synth import synthesize_chessboard_frame, write_frame_set

    pattern = parse_pattern(args.chessboard)
    if not (args.square_mm > 0):
        raise ValueError(f"--square-mm must be positive, got {args.square_mm!r}")
    fs = synthesize_chessboard_frame(
        camera, pattern=pattern, square_mm=args.square_mm, angle_deg=args.board_angle_deg,
        origin_mm=args.board_offset_mm, exposure_s=args.exposures[-1], seed=args.seed, e_per_dn=args.e_per_dn,
        read_noise_dn=args.read_noise, black_level=args.black_level, white_level=args.white_level,
        cfa_pattern=args.cfa_pattern,
    )
    written = write_frame_set(args.out, fs)
    flat = _write_flat(args, camera, fs.sensor) if args.flat else None
    summary = {"frames": [str(p) for p in written.frames], "sidecar": str(written.sidecar),
               "pattern": list(pattern), "square_mm": args.square_mm, "board": fs.truth["board"],
               "pixel_pitch_mm": args.pixel_pitch_mm}
    if flat is not None:
        summary["flat"] = str(flat)
    if args.json:
        json.dump(summary, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    print(f"wrote {summary['frames'][0]}: a {pattern[0]}x{pattern[1]} chessboard (inner corners) of "
          f"{args.square_mm:g} mm squares, {args.pixel_pitch_mm:.4g} mm pitch; truth in {summary['sidecar']}"
          + (f"; flat {flat}" if flat is not None else ""))
    return 0
