"""Calibrate a rig: camera-to-screen geometry (chessboard) and screen response (reference).

'geometry' fits the image → screen mapping (lens distortion, tilt, pitch) from one photograph of a
chessboard lying on the screen; 'screen' measures the diffuser's angular response T(θ) from frames of
a reference suspension whose phase function is known; 'coefficients' measures σt and σs of a medium
against a clear-water reference; 'bracket' proposes exposure times from a test shot; 'show' prints a
calibration file. 'geometry' and 'screen' write a RigCalibration (YAML or JSON by the suffix of --out);
they refuse bad input with a message that names the cause and write nothing, and replace the output
atomically.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from . import calibrate_capture
from ._argtypes import CHANNELS, channels, coefficients
from ._calfile import load_calibration_dict
from ._output import check_output_path, write_output, write_with_plot
from ._progress import StageBars


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("calibrate", description=__doc__, help="calibrate a rig: camera-to-screen "
                              "geometry (chessboard) and screen response (reference)")
    sub = p.add_subparsers(dest="calibrate_command", metavar="STEP", required=True)

    g = sub.add_parser("geometry", help="image → screen mapping from a chessboard photograph")
    g.add_argument("image", metavar="IMAGE", help="RAW (LibRaw) or linear TIFF/EXR/PNG of the chessboard on the screen")
    g.add_argument("--pattern", required=True, help="inner corners COLSxROWS, e.g. 11x8")
    g.add_argument("--square-mm", type=float, required=True, help="square size of the board, mm")
    g.add_argument("--rig-id", default=None, help="rig identifier (default: from --calibration, else 'rig')")
    g.add_argument("--calibration", default=None, help="existing calibration to update (YAML/JSON)")
    g.add_argument("--depth-mm", type=float, default=None, help="liquid depth L, mm, if the file should carry it")
    g.add_argument("--radial-terms", type=int, choices=(1, 2, 3), default=None,
                   help="radial distortion terms (default: chosen by BIC)")
    g.add_argument("--out", required=True, metavar="FILE", help="output calibration file (.yaml/.yml or .json)")
    g.add_argument("--plot", default=None, help="also write a check plot (PNG)")
    g.add_argument("--json", action="store_true", help="print the fit's numbers as JSON on stdout")
    g.set_defaults(func=run_geometry)

    s = sub.add_parser("screen", help="diffuser angular response T(θ) from a reference of known phase function")
    s.add_argument("frames", nargs="+", metavar="FRAME", help="frames of one capture of the reference (a bracket)")
    s.add_argument("--calibration", required=True, help="the rig's calibration (with its geometry), YAML/JSON")
    s.add_argument("--depth-mm", type=float, default=None, help="liquid depth L of the reference, mm")
    s.add_argument("--sigma-t", type=coefficients, required=True, help="reference extinction σt, mm⁻¹: R[,G,B]")
    s.add_argument("--sigma-s", type=coefficients, required=True, help="reference scattering σs, mm⁻¹: R[,G,B]")
    s.add_argument("--phase", required=True,
                   help="known phase function of the reference: mie:… (beads of a stated size) | hg:G | table:FILE")
    s.add_argument("--flat", default=None, help="flat field (divides out vignetting)")
    s.add_argument("--dark", default=None, help="dark frame")
    s.add_argument("--channels", type=channels, default=list(CHANNELS), help="channels that enter the fit")
    s.add_argument("--ms-correction", choices=("auto", "on", "off"), default="auto",
                   help="trace the reference's multiple scattering (weighted by T) and fit with it")
    s.add_argument("--max-degree", type=int, default=6, help="largest degree in sin²θ of T")
    s.add_argument("--out", required=True, metavar="FILE", help="output calibration file (.yaml/.yml or .json)")
    s.add_argument("--plot", default=None, help="also write a plot of T(θ) (PNG)")
    s.add_argument("--json", action="store_true", help="print the fit's numbers as JSON on stdout")
    s.add_argument("--no-progress", action="store_true",
                   help="no progress bar on stderr (the traces of the multiple-scattering correction)")
    s.set_defaults(func=run_screen)

    calibrate_capture.register(sub)

    w = sub.add_parser("show", help="print a calibration file readably")
    w.add_argument("calibration", metavar="FILE", help="calibration file (YAML/JSON)")
    w.set_defaults(func=run_show)


# ---------------------------------------------------------------------------------------------


def _validated(data: dict[str, Any], what: str) -> Any:
    """Validate a (possibly depth-less) calibration dict; returns the dict back (JSON-ready)."""

    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas import RigCalibration

    probe = dict(data)
    probe.setdefault("depth_mm", 1.0)  # a geometry-only calibration need not know the depth yet
    try:
        cal = RigCalibration.model_validate(probe)
    except ValidationError as exc:
        raise ValueError(f"{what}: not a valid rig calibration: {exc.errors()[0]['loc']}: {exc.errors()[0]['msg']}") from exc
    out = cal.model_dump(mode="json", exclude_none=True)
    if "depth_mm" not in data:
        out.pop("depth_mm", None)
    return out


def _write(path: str, data: dict[str, Any]) -> None:
    """The calibration as YAML (``.yaml``/``.yml``) or JSON, written atomically."""
    if Path(path).suffix.lower() in (".yaml", ".yml"):
        import yaml  # lazy: PyYAML, only for YAML files

        text = yaml.safe_dump(data, sort_keys=False, allow_unicode=True)
    else:
        text = json.dumps(data, indent=1, ensure_ascii=False) + "\n"
    write_output(path, text)


def _check_out(path: str) -> None:
    check_output_path(path, option="--out")
    if Path(path).suffix.lower() not in (".yaml", ".yml", ".json"):
        raise ValueError(f"--out {path!r}: use a .yaml, .yml or .json file name")


def _set_depth(base: dict[str, Any], depth_mm: float | None) -> None:
    """Put ``--depth-mm`` (mm) into the calibration dict when given; refuse a non-positive or non-finite one."""
    if depth_mm is None:
        return
    if not (math.isfinite(depth_mm) and depth_mm > 0):
        raise ValueError(f"--depth-mm must be a positive number of millimetres, got {depth_mm!r}")
    base["depth_mm"] = depth_mm


def _print_summary(summary: dict[str, Any], as_json: bool, text: str) -> int:
    """The command's summary: ``text`` for a person, or (``as_json``) indented JSON on stdout; exit status 0."""
    if as_json:
        json.dump(summary, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        print(text)
    return 0


def geometry_text(s: dict[str, Any]) -> str:
    """The geometry fit for a person: where it went, the pitch, the residual, the distortion."""
    pc = s["pitch_corners_mm"] or []
    k = ", ".join(f"k{i + 1} = {v:+.3g}" for i, v in enumerate(s["radial"])) or "no radial terms"
    p1, p2 = (list(s["tangential"]) + [0.0, 0.0])[:2]
    return "\n".join([
        f"wrote {s['out']}: rig {s['rig_id']}, geometry from {s['corners']} corners",
        f"  pitch {s['pitch_center_mm']:.5g} mm at the image centre"
        + (f" ({min(pc):.5g}–{max(pc):.5g} mm at the corners)" if pc else ""),
        f"  residual rms {s['residual_rms_mm'] * 1e3:.1f} µm ({s['residual_rms_px']:.3f} px), "
        f"max {s['residual_max_mm'] * 1e3:.1f} µm",
        f"  distortion {k}; p1 = {p1:+.3g}, p2 = {p2:+.3g}",
    ])


def screen_text(s: dict[str, Any], response: Any) -> str:
    """The screen-response fit for a person: where it went, the range, T(θ) at a few angles, the fit."""
    lo, hi = s["theta_range_deg"]
    lines = [f"wrote {s['out']}: screen response T(θ) calibrated over {lo:.1f}–{hi:.1f}°"
             + (" (multiple scattering traced)" if s["ms_correction"] else ""),
             f"  {s['model']}; χ²/dof {s['chi2_reduced']:.3g}"]
    th = [math.degrees(t) for t in response.theta]
    cols = []
    for deg in range(10, int(hi) + 1, 10):
        i = min(range(len(th)), key=lambda j: abs(th[j] - deg))
        cols.append(f"T({deg}°) = {response.values[i]:.3f} ± {response.sigma[i]:.3f}")
    cols.append(f"T({hi:.0f}°) = {s['T_at_max']:.3f} ± {s['sigma_at_max']:.3f}")
    lines.append("  " + ", ".join(cols))
    return "\n".join(lines)


# What a camera-to-screen rig can be. The screen faces a liquid cell a few centimetres to a few decimetres
# across, photographed whole by one camera (sensor pixels 1-10 µm, from macro at 2:1 to a wide view):
# * a chessboard square of 0.5-50 mm is what is printed or etched for such a screen; below 10 µm nothing can
#   be printed or resolved, above 100 mm an 11x8 board would be over a metre wide: impossible, refused;
# * the pitch (screen mm per image pixel) is 0.005-2 mm on such rigs (a 3.8 mm board square spans ~50 px at
#   0.08 mm); below 0.5 µm a pixel would be smaller than the wavelength, above 5 mm the 2000 px of an image
#   would span 10 m: impossible, refused. Between the two sets of bounds: a warning line, the file is written.
SQUARE_MM_POSSIBLE, SQUARE_MM_USUAL = (0.01, 100.0), (0.5, 50.0)
PITCH_MM_POSSIBLE, PITCH_MM_USUAL = (0.0005, 5.0), (0.005, 2.0)


def plausibility(name: str, value: float, possible: tuple[float, float], usual: tuple[float, float],
                 hint: str) -> str | None:
    """A warning for a value outside the usual range; ``ValueError`` outside the possible one (or not finite)."""
    if not (math.isfinite(value) and possible[0] <= value <= possible[1]):
        raise ValueError(f"{name} = {value:g} mm is impossible for a camera-to-screen rig "
                         f"(it lies between {possible[0]:g} and {possible[1]:g} mm){hint}")
    if not usual[0] <= value <= usual[1]:
        return (f"warning: {name} = {value:g} mm is unusual for a camera-to-screen rig "
                f"(usually {usual[0]:g}-{usual[1]:g} mm){hint}")
    return None


def run_geometry(args: argparse.Namespace) -> int:
    # lazy: the science modules (NumPy, SciPy): slow to import, not needed for --help
    from phasecat.pipelines.calibration.geometry import calibrate_geometry, plot_geometry

    hint = "; is --square-mm in millimetres?"
    warnings = [plausibility("--square-mm", args.square_mm, SQUARE_MM_POSSIBLE, SQUARE_MM_USUAL, hint)]
    _check_out(args.out)
    base: dict[str, Any] = load_calibration_dict(args.calibration) if args.calibration else {}
    if args.rig_id:
        if base.get("rig_id") not in (None, args.rig_id):
            raise ValueError(f"--calibration {args.calibration!r} is for rig {base['rig_id']!r}, not {args.rig_id!r}")
        base["rig_id"] = args.rig_id
    base.setdefault("rig_id", "rig")
    _set_depth(base, args.depth_mm)
    cal = calibrate_geometry(args.image, pattern=args.pattern, square_mm=args.square_mm,
                             radial_terms=args.radial_terms)
    m = cal.mapping
    warnings.append(plausibility("pixel_pitch_mm", m.pitch_center_mm, PITCH_MM_POSSIBLE, PITCH_MM_USUAL,
                                 f" (from --square-mm {args.square_mm:g}){hint}"))
    for line in filter(None, warnings):
        print(f"phasecat calibrate geometry: {line}", file=sys.stderr)
    base["mapping"] = m.model_dump(mode="json")
    base["pixel_pitch_mm"] = m.pitch_center_mm
    data = _validated(base, "--out")
    write_with_plot(lambda: _write(args.out, data), args.plot, lambda p: plot_geometry(cal, p))
    summary = {
        "out": args.out, "rig_id": data["rig_id"], "corners": m.n_points,
        "residual_rms_mm": m.residual_rms_mm, "residual_max_mm": m.residual_max_mm,
        "residual_rms_px": m.residual_rms_px, "pitch_center_mm": m.pitch_center_mm,
        "pitch_corners_mm": m.pitch_corners_mm, "radial": m.radial, "tangential": list(m.tangential),
        "timings_s": cal.timings_s,
    }
    return _print_summary(summary, args.json, geometry_text(summary))


def run_screen(args: argparse.Namespace) -> int:
    # lazy: the science modules and the schemas: slow imports, not needed for --help
    from phasecat.pipelines.calibration.screen import calibrate_screen_response, plot_screen_response
    from phasecat.schemas import RigCalibration

    _check_out(args.out)
    base = load_calibration_dict(args.calibration)
    _set_depth(base, args.depth_mm)
    if "depth_mm" not in base:
        raise ValueError("--depth-mm is required (the calibration file does not give the depth)")
    for f in args.frames:
        if not Path(f).is_file():
            raise FileNotFoundError(f"frame file not found: {f!r}")
    cal = RigCalibration.model_validate(base)
    bars = StageBars(not args.no_progress)
    try:
        sc = calibrate_screen_response(
            list(args.frames), calibration=cal, phase=args.phase, sigma_t=args.sigma_t, sigma_s=args.sigma_s,
            channels=args.channels, flat=args.flat, dark=args.dark, ms_correction=args.ms_correction,
            max_degree=args.max_degree,
            progress=lambda done, total: bars.step("multiple-scattering traces", done, total, "trace"))
    finally:
        bars.close()
    base["screen_response"] = sc.response.model_dump(mode="json")
    data = _validated(base, "--out")
    write_with_plot(lambda: _write(args.out, data), args.plot,
                    lambda p: plot_screen_response(sc.response, p))
    r = sc.response
    summary = {
        "out": args.out, "theta_range_deg": [math.degrees(r.theta_min), math.degrees(r.theta_max)],
        "T_at_max": r.values[-1], "sigma_at_max": r.sigma[-1], "model": r.model, "chi2_reduced": r.chi2_reduced,
        "ms_correction": bool(r.reference and r.reference.ms_correction), "timings_s": sc.timings_s,
    }
    return _print_summary(summary, args.json, screen_text(summary, r))


def describe(data: dict[str, Any]) -> str:
    """A calibration dict as readable text."""
    lines = [f"rig {data.get('rig_id', '?')}"]
    depth = data.get("depth_mm")
    lines.append(f"  depth L           {depth:.4g} mm" if depth else "  depth L           not set (give --depth-mm)")
    lines.append(f"  pixel pitch       {data.get('pixel_pitch_mm', float('nan')):.5g} mm"
                 + (" (the mapping's, at the image centre)" if data.get("mapping") else " (one nominal pitch)"))
    for key, label in (("beam_radius_mm", "beam radius"), ("screen_radius_mm", "screen radius")):
        if data.get(key) is not None:
            lines.append(f"  {label:<17} {data[key]:.4g} mm")
    m = data.get("mapping")
    if m:
        lines.append(f"  mapping           {m['model']}: image {m['image_size'][0]}x{m['image_size'][1]} px, "
                     f"{m['n_points']} corners" + (f" of a {m['pattern'][0]}x{m['pattern'][1]} board, "
                                                   f"{m['square_mm']:g} mm squares" if m.get('pattern') else ""))
        lines.append(f"    residual        rms {m['residual_rms_mm'] * 1e3:.1f} µm, max {m['residual_max_mm'] * 1e3:.1f} µm"
                     f" ({m['residual_rms_px']:.3f} px rms)")
        k = ", ".join(f"k{i + 1} = {v:+.4g}" for i, v in enumerate(m.get("radial", [])))
        p = m.get("tangential", [0, 0])
        lines.append(f"    distortion      {k or 'none'}; p1 = {p[0]:+.3g}, p2 = {p[1]:+.3g} (normalised by "
                     f"{m['scale_px']:.1f} px)")
        pc = m.get("pitch_corners_mm") or []
        lines.append(f"    local pitch     centre {m['pitch_center_mm'] * 1e3:.2f} µm"
                     + (f", corners {min(pc) * 1e3:.2f}–{max(pc) * 1e3:.2f} µm" if pc else ""))
    else:
        lines.append("  mapping           none: one nominal pitch")
    sr = data.get("screen_response")
    if sr:
        # lazy: NumPy: slow to import, not needed for --help
        import numpy as np

        th = np.asarray(sr["theta"])
        t = np.asarray(sr["values"])
        s = np.asarray(sr["sigma"])
        lines.append(f"  screen response   {sr.get('model', '')}; calibrated "
                     f"{math.degrees(sr['theta_min']):.1f}–{math.degrees(sr['theta_max']):.1f}°")
        ref = sr.get("reference") or {}
        if ref:
            lines.append(f"    reference       {ref.get('phase')}, L = {ref.get('depth_mm')} mm"
                         + (", multiple scattering traced" if ref.get("ms_correction") else ""))
        for deg in (0, 10, 20, 30, 40, 50, 60, 70, 80):
            a = math.radians(deg)
            if a <= th[-1] + 1e-9:
                lines.append(f"    T({deg:>2d}°)         {np.interp(a, th, t):.4f} ± {np.interp(a, th, s):.4f}")
    else:
        lines.append("  screen response   none: T(θ) = 1")
    return "\n".join(lines)


def run_show(args: argparse.Namespace) -> int:
    data = _validated(load_calibration_dict(args.calibration), args.calibration)
    print(describe(data))
    return 0
