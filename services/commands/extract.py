"""Measure p(θ) per colour channel from camera frames of the diffusing screen.

Frames are RAW files (DNG, NEF, CR2, ARW… through LibRaw, on the CFA mosaic), linear TIFF/EXR/PNG, or
.zip/.tar archives of them; several frames form one exposure bracket. Writes an ExtractionResult JSON
(p in sr⁻¹ with ∫p dω = 1, θ in radians) atomically (temporary file + rename: a failure leaves no
partial output), and optionally a plot.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import tarfile
import tempfile
import zipfile
from pathlib import Path
from typing import Any

from pydantic import TypeAdapter, ValidationError

from ._argtypes import CHANNELS, center, channels, coefficients, numbers
from ._calfile import load_calibration_dict
from ._output import check_output_path, write_output, write_with_plot

ARCHIVE_SUFFIXES = (".zip", ".tar", ".tar.gz", ".tgz", ".tar.bz2", ".tar.xz")


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("extract", description=__doc__,
                              help="extract per-channel non-parametric phase functions from RAW frames")
    p.add_argument("frames", nargs="+", metavar="FRAME", help="frames of one capture (an exposure bracket), or archives")
    p.add_argument("--depth-mm", type=float, default=None, help="liquid depth L, mm (or from --calibration)")
    p.add_argument("--pixel-pitch-mm", type=float, default=None, help="pixel size on the screen, mm (or from --calibration)")
    p.add_argument("--calibration", default=None,
                   help="RigCalibration (YAML/JSON, e.g. from 'phasecat calibrate'); the options below override it, "
                   "except that a calibrated mapping wins over --pixel-pitch-mm")
    p.add_argument("--screen-radius-mm", type=float, default=None, help="usable screen radius, mm")
    p.add_argument("--beam-radius-mm", type=float, default=None, help="beam radius, mm (top-hat)")
    p.add_argument("--center", type=center, default=None, help="beam centre X,Y in pixels (default: found)")
    p.add_argument("--dark", default=None, help="dark frame")
    p.add_argument("--flat", default=None, help="flat field")
    p.add_argument("--reference", default=None, help="clear-water frame of the same rig (σt, σs from it)")
    p.add_argument("--sigma-t", type=coefficients, default=None, help="extinction σt, mm⁻¹: one value or R,G,B")
    p.add_argument("--sigma-s", type=coefficients, default=None, help="scattering σs, mm⁻¹: one value or R,G,B")
    p.add_argument("--method", choices=("inverse", "exact", "paper"), default="inverse", help="estimator")
    p.add_argument("--channels", type=channels, default=list(CHANNELS), help="channels to extract")
    p.add_argument("--ms-correction", choices=("auto", "on", "off"), default="auto",
                   help="multiple-scattering correction with the photon tracer")
    p.add_argument("--n-theta", type=int, default=181, help="samples of the output θ grid")
    p.add_argument("--option", type=option, nargs="+", action="extend", default=None, metavar="KEY=VALUE",
                   help="estimator tuning, e.g. regularisation_rule=gcv ms_photons=200000 ms_method=fixed_point "
                   "normalisation=sphere (the fields of ExtractionOptions: regularisation_rule, normalisation, "
                   "ms_method, ms_max_iterations, ms_seed, ms_photons, ms_max_ratio, ms_final_photons)")
    p.add_argument("--exposures", type=lambda t: numbers(t, "exposures"), default=None,
                   help="exposure times, s, one per frame, when the files do not carry them")
    p.add_argument("--truth", default=None, help="synthetic truth sidecar JSON (for the plot and the error report)")
    p.add_argument("--out", required=True, metavar="FILE", help="output file: the ExtractionResult JSON")
    p.add_argument("--plot", default=None, help="also write a PNG plot")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--medium", default=None, metavar="SLUG",
                   help="catalogue slug of the medium, kept in the result (for 'catalogue publish')")
    p.add_argument("--conditions", type=condition, nargs="+", action="extend", default=None, metavar="KEY=VALUE",
                   help="measurement conditions kept in the result, e.g. dilution=1/100 temperature_c=20 "
                   "('render' reads the dilution from them)")
    p.add_argument("--json", action="store_true",
                   help="print a machine-readable summary (JSON) on stdout instead of one line of text")
    p.add_argument("--strict", action="store_true",
                   help=f"exit with status {STRICT_EXIT} when any quality flag has severity error "
                   "(the result is still written)")
    p.set_defaults(func=run)


def condition(text: str) -> tuple[str, str | float]:
    """``KEY=VALUE``; a plain number becomes a float, anything else (``1/100``, ``whole milk``) stays text."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key or not value.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    value = value.strip()
    try:
        number = float(value)
    except ValueError:
        return key, value
    return key, (number if math.isfinite(number) else value)


def option(text: str) -> tuple[str, str]:
    """``KEY=VALUE`` of ``--option``; the value stays text, the options' types read it (``200000`` → int)."""
    key, sep, value = text.partition("=")
    key, value = key.strip(), value.strip()
    if not sep or not key or not value:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, e.g. ms_photons=200000, got {text!r}")
    return key, value


#: the ExtractionOptions fields that have their own flag: ``--option`` does not set them
OWN_FLAGS = {"method": "--method", "channels": "--channels", "ms_correction": "--ms-correction",
             "n_theta": "--n-theta"}


def extraction_options(args: argparse.Namespace) -> Any:
    """The ExtractionOptions of the flags and ``--option KEY=VALUE …``; a refused value is one line
    naming the flag, the key and, for an unknown key, the nearest valid one."""
    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas import ExtractionOptions

    given: dict[str, str] = {}
    for key, value in args.option or []:
        if key in OWN_FLAGS:
            raise ValueError(f"--option {key}: set it with {OWN_FLAGS[key]}")
        if key in given and given[key] != value:
            raise ValueError(f"--option {key}: given twice ({given[key]!r} and {value!r})")
        given[key] = value
    data: dict[str, Any] = {"method": args.method, "channels": args.channels, "ms_correction": args.ms_correction,
                            "n_theta": args.n_theta, **given}
    try:
        return ExtractionOptions.model_validate(data)
    except ValidationError as exc:
        lines = []
        for err in exc.errors(include_url=False):
            key = str(err["loc"][0]) if err["loc"] else ""
            flag = f"--option {key}" if key in given or key not in OWN_FLAGS else OWN_FLAGS[key]
            msg = str(err["msg"]).removeprefix("Value error, ")
            if err["type"] not in ("value_error", "unknown_key"):
                msg += f" (got {err.get('input')!r})"
            lines.append(f"{flag}: {msg}")
        raise ValueError("; ".join(lines)) from None


def measurement_conditions(args: argparse.Namespace) -> Any:
    """``--conditions KEY=VALUE …`` as MeasurementConditions (None without the option); a refused key or
    value is one line naming it (an unknown key with the nearest valid one)."""
    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas import MeasurementConditions
    from phasecat.schemas.common import one_line

    if not args.conditions:
        return None
    try:
        return MeasurementConditions.model_validate(dict(args.conditions))
    except ValidationError as exc:
        raise ValueError(one_line(exc, prefix="--conditions ")) from None


#: Exit status of ``--strict`` when the result carries an error-severity quality flag.
STRICT_EXIT = 3


def summary_text(result: Any) -> str:
    """What a user must see after an extraction, per channel: the measured range (degrees), g ± 1σ and how
    much of it comes from measured angles, the agreement of the two normalisations, and every quality flag."""
    diags = {d.channel: d for d in result.diagnostics}
    lines = [f"extraction ({result.method.value}): {len(result.channels)} channel(s)"]
    for t in result.channels:
        d = diags.get(t.channel)
        parts = [f"  {t.channel.value}:"]
        if d is not None:
            parts.append(f"measured {math.degrees(d.theta_min):.1f}°–{math.degrees(d.theta_max):.1f}°")
        g = f"g = {t.g:.3f}"
        if d is not None and d.g_std is not None:
            g += f" ± {d.g_std:.3f}"
        parts.append(g)
        if d is not None and d.g_measured is not None and d.mass_measured is not None:
            parts.append(f"({d.g_measured:.3f} of it and {d.mass_measured:.0%} of ∫p dω from measured angles)")
        if d is not None and d.normalisation_disagreement is not None:
            s = d.normalisation_disagreement_sigma
            parts.append(f"beam and sphere normalisations differ by {d.normalisation_disagreement:+.1%}"
                         + ("" if s is None else f" ± {s:.1%}"
                            + (" (beyond its σ: see the warning)" if abs(d.normalisation_disagreement) > s else "")))
        elif d is not None:
            parts.append("normalisation from the sphere only (no unsaturated beam)")
        lines.append(" ".join(parts))
    if result.quality_flags:
        lines.append(f"quality flags ({len(result.quality_flags)}):")
        for f in result.quality_flags:
            where = f"[{f.channel.value}]" if f.channel else ""
            lines.append(f"  {f.severity.upper():<7} {f.code}{where}: {f.message}")
    else:
        lines.append("quality flags: none")
    return "\n".join(lines)


def _is_archive(path: str) -> bool:
    return path.lower().endswith(ARCHIVE_SUFFIXES)


def _archive_members(path: str, progress: bool) -> list[tuple[str, bytes]]:
    """(name, bytes) of every regular file in a zip/tar archive, sorted by name."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"archive not found: {path!r}")
    out: list[tuple[str, bytes]] = []
    try:
        if path.lower().endswith(".zip"):
            with zipfile.ZipFile(path) as zf:
                names = sorted(n for n in zf.namelist() if not n.endswith("/"))
                for n in _bar(names, f"read {Path(path).name}", progress):
                    out.append((f"{path}:{n}", zf.read(n)))
        else:
            with tarfile.open(path) as tf:
                members = sorted((m for m in tf.getmembers() if m.isfile()), key=lambda m: m.name)
                for m in _bar(members, f"read {Path(path).name}", progress):
                    fh = tf.extractfile(m)
                    assert fh is not None
                    out.append((f"{path}:{m.name}", fh.read()))
    except (zipfile.BadZipFile, tarfile.TarError, EOFError, OSError) as exc:
        raise ValueError(f"{path}: unreadable archive: {exc}") from exc
    if not out:
        raise ValueError(f"{path}: archive holds no files")
    return out


def _bar(items: Any, desc: str, enabled: bool) -> Any:
    if not enabled:
        return items
    # lazy: tqdm, only with a progress bar
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit="file", file=sys.stderr)


def _load_inputs(paths: list[str], progress: bool, exposures: list[float] | None, sidecar: dict[str, Any] | None) -> list[Any]:
    """Frames as paths or decoded frames (archive members are decoded from memory)."""
    # lazy: the science modules (NumPy, SciPy): slow to import, not needed for --help
    from phasecat.pipelines.rawio import load_frame, read_raw

    frames: list[Any] = []
    for path in paths:
        if _is_archive(path):
            for name, data in _archive_members(path, progress):
                suffix = Path(name).suffix.lower()
                if suffix in (".json", ".txt", ".md"):
                    continue
                if suffix in (".tif", ".tiff", ".exr", ".png", ".hdr", ".pfm"):
                    with tempfile.NamedTemporaryFile(suffix=suffix) as tmp:
                        tmp.write(data)
                        tmp.flush()
                        frames.append(load_frame(tmp.name))
                    continue
                fr = read_raw(data, sidecar=sidecar)
                frames.append(_renamed(fr, name))
        else:
            if sidecar is not None and Path(path).suffix.lower() not in (".tif", ".tiff", ".exr", ".png"):
                if not Path(path).is_file():
                    raise FileNotFoundError(f"frame file not found: {path!r}")
                frames.append(read_raw(path, sidecar=sidecar))
            else:
                frames.append(path)
    if exposures is not None and len(exposures) != len(frames):
        raise ValueError(f"--exposures has {len(exposures)} values for {len(frames)} frames")
    return frames


def _renamed(fr: Any, name: str) -> Any:
    return dataclasses.replace(fr, source=name)


def _truth_models(sidecar: dict[str, Any]) -> dict[str, Any]:
    # lazy: the science modules (NumPy, SciPy): slow to import, not needed for --help
    from phasecat.pipelines.phase import phase_per_channel

    tables = sidecar.get("phase") or {}
    return phase_per_channel(tables, channels=list(tables), name="truth sidecar phase")


def _read_json(path: str, option: str) -> Any:
    """The JSON document in ``path``; a missing file raises ``FileNotFoundError``, an unreadable or
    malformed one ``ValueError`` naming ``option``."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{option} {path!r} is not readable JSON: {exc}") from exc


def _calibration(args: argparse.Namespace) -> Any:
    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas import RigCalibration

    base: dict[str, Any] = {"rig_id": "cli"}
    if args.calibration:
        if Path(args.calibration).suffix.lower() in (".yaml", ".yml"):
            base = load_calibration_dict(args.calibration)
        else:
            base = _read_json(args.calibration, "--calibration")
            base = dict(base.get("calibration", base)) if isinstance(base, dict) else {}
    # a calibrated mapping places every sample: a nominal pitch given as well is not used
    pitch_arg = None if base.get("mapping") else args.pixel_pitch_mm
    for key, val in (
        ("depth_mm", args.depth_mm), ("pixel_pitch_mm", pitch_arg),
        ("screen_radius_mm", args.screen_radius_mm), ("beam_radius_mm", args.beam_radius_mm),
        ("beam_center_px", args.center),
    ):
        if val is not None:
            base[key] = val
    for key, flag in (("depth_mm", "--depth-mm"), ("pixel_pitch_mm", "--pixel-pitch-mm")):
        if key not in base:
            raise ValueError(f"{flag} is required (or give it in --calibration)")
        v = base[key]
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{flag} must be a positive number of millimetres, got {v!r}")
    return RigCalibration.model_validate(base)


def run(args: argparse.Namespace) -> int:
    # lazy: the science modules and the schemas: slow imports, not needed for --help
    import numpy as np

    from phasecat.pipelines.extract import extract_frame_set, plot_extraction
    from phasecat.schemas import Channel, ChannelCoefficients

    # the options and conditions first: a typo is refused before any frame is read
    options = extraction_options(args)
    conditions = measurement_conditions(args)
    check_output_path(args.out, option="--out")
    check_output_path(args.plot, option="--plot")
    if args.medium is not None:
        # lazy: the schemas (pydantic models): slow to import, not needed for --help
        from phasecat.schemas.common import Slug

        try:
            TypeAdapter(Slug).validate_python(args.medium)
        except ValidationError as exc:
            raise ValueError(f"--medium {args.medium!r} is not a slug: {exc.errors()[0]['msg']}") from None
    progress = not args.no_progress
    calibration = _calibration(args)
    if (args.sigma_t is None) != (args.sigma_s is None):
        raise ValueError("give --sigma-t and --sigma-s together")
    coefficients = None
    if args.sigma_t is not None:
        coefficients = {}
        for c, st, ss in zip(CHANNELS, args.sigma_t, args.sigma_s, strict=True):
            try:
                coefficients[Channel(c)] = ChannelCoefficients(sigma_t=st, sigma_s=ss)
            except ValidationError as exc:
                # lazy: the schemas (pydantic models): slow to import, not needed for --help
                from phasecat.schemas.common import one_line

                raise ValueError(f"--sigma-t/--sigma-s, channel {c}: {one_line(exc)}") from None
    sidecar = _read_json(args.truth, "--truth") if args.truth else None
    frames = _load_inputs(list(args.frames), progress, args.exposures, sidecar)
    result = extract_frame_set(
        frames, calibration=calibration, options=options, coefficients=coefficients, dark=args.dark,
        flat=args.flat, reference=args.reference, exposure_times_s=args.exposures, progress=progress,
    )
    # what later steps need, kept with the result: the medium, the coefficients used, the conditions
    used = dict(coefficients or {})
    for d in result.diagnostics:
        if d.channel not in used and d.coefficients_estimated is not None:
            used[d.channel] = d.coefficients_estimated
    result = result.model_copy(update={
        "medium": args.medium or result.medium,
        "coefficients": used,
        "conditions": conditions,
    })
    if args.pixel_pitch_mm is not None and calibration.mapping is not None:
        # lazy: the schemas (pydantic models): slow to import, not needed for --help
        from phasecat.schemas import QualityFlag

        result.quality_flags.append(QualityFlag(
            code="pixel_pitch_ignored", severity="info",
            message=f"--pixel-pitch-mm {args.pixel_pitch_mm:g} was not used: the calibration's mapping places every "
            f"sample (local pitch {calibration.mapping.pitch_center_mm:.4g} mm at the image centre)"))
    truth = _truth_models(sidecar) if sidecar else None
    summary: dict[str, Any] = {
        "out": args.out,
        "method": result.method.value,
        "beam_center_px": result.beam_center_px,
        "channels": {},
        "quality_flags": [f.code + (f"[{f.channel.value}]" if f.channel else "") for f in result.quality_flags],
        "timings_s": result.timings_s,
    }
    for t in result.channels:
        entry: dict[str, Any] = {"g": t.g}
        if truth and t.channel.value in truth:
            th = t.theta_array()
            m = np.asarray(t.measured, bool)
            tv = truth[t.channel.value].pdf(th)
            entry["rms_rel_error_measured"] = float(np.sqrt(np.mean((t.values_array()[m] / tv[m] - 1) ** 2)))
        summary["channels"][t.channel.value] = entry
    write_with_plot(lambda: write_output(args.out, result.model_dump_json(indent=1) + "\n"), args.plot,
                    lambda p: plot_extraction(result, p, truth=truth))
    print(summary_text(result), file=sys.stderr)
    if args.json:
        json.dump(summary, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        gs = ", ".join(f"{t.channel.value} g={t.g:.3f}" for t in result.channels)
        print(f"wrote {args.out} ({gs}; {len(result.quality_flags)} quality flag(s))")
    errors = [f for f in result.quality_flags if f.severity == "error"]
    if errors and args.strict:
        print(f"phasecat extract: --strict: {len(errors)} error-severity quality flag(s): "
              + ", ".join(f.code + (f"[{f.channel.value}]" if f.channel else "") for f in errors), file=sys.stderr)
        return STRICT_EXIT
    return 0

