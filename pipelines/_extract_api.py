"""The work behind :func:`phasecat.extract` (:mod:`phasecat.pipelines.api`): the rig geometry from a
calibration and the keywords, the extraction, what the result keeps (medium, coefficients,
conditions) and the files it is written to, as ``phasecat extract`` does.  Imported on the first call only: it loads NumPy, pydantic
and the extraction."""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml
from pydantic import TypeAdapter, ValidationError

from ..schemas import (
    ChannelCoefficients,
    ExtractionOptions,
    ExtractionResult,
    MeasurementConditions,
    QualityFlag,
    RigCalibration,
)
from ..schemas.common import Slug, one_line
from .extract import extract_frame_set


def rig_calibration(calibration: Any, **overrides: Any) -> RigCalibration:
    """A calibration (object, file or None) with the keyword geometry laid over it; a calibrated mapping
    keeps its own pitch (``pixel_pitch_mm`` is then not used)."""
    if isinstance(calibration, RigCalibration):
        base: dict[str, Any] = calibration.model_dump()
    elif calibration is None:
        base = {"rig_id": "python-api"}
    else:
        base = _calibration_file(Path(calibration))
    if base.get("mapping"):
        overrides.pop("pixel_pitch_mm", None)
    base.update({k: v for k, v in overrides.items() if v is not None})
    for key in ("depth_mm", "pixel_pitch_mm"):
        if key not in base:
            raise ValueError(f"{key} is required (or give it in the calibration)")
        v = base[key]
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ValueError(f"{key} must be a positive number of millimetres, got {v!r}")
    try:
        return RigCalibration.model_validate(base)
    except ValidationError as exc:
        raise ValueError(one_line(exc, prefix="calibration.")) from None


def _calibration_file(path: Path) -> dict[str, Any]:
    """A calibration file (YAML or JSON, bare or under ``calibration``) as a dict."""
    if not path.is_file():
        raise FileNotFoundError(f"calibration file not found: {str(path)!r}")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))  # JSON is YAML
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ValueError(f"calibration file {str(path)!r} is not readable YAML or JSON: {exc}") from None
    if isinstance(data, dict) and isinstance(data.get("calibration"), dict):
        data = data["calibration"]
    if not isinstance(data, dict):
        raise ValueError(f"calibration file {str(path)!r}: expected a RigCalibration object")
    return dict(data)


def _conditions(conditions: Any) -> MeasurementConditions | None:
    if conditions is None or isinstance(conditions, MeasurementConditions):
        return conditions
    if not isinstance(conditions, Mapping):
        raise ValueError(f"conditions must be a mapping such as {{'dilution': '1/100'}}, got {conditions!r}")
    try:
        return MeasurementConditions.model_validate(dict(conditions))
    except ValidationError as exc:
        raise ValueError(one_line(exc, prefix="conditions.")) from None


def _medium(medium: str | None) -> str | None:
    if medium is None:
        return None
    try:
        return str(TypeAdapter(Slug).validate_python(medium))
    except ValidationError as exc:
        raise ValueError(f"medium {medium!r} is not a slug: {exc.errors()[0]['msg']}") from None


def truth_models(truth: Any, channels: Sequence[str]) -> dict[str, Any] | None:
    """Phase models per channel from a synthetic capture's sidecar JSON, a spec, a model or a mapping."""
    from .phase import phase_per_channel

    if truth is None:
        return None
    if isinstance(truth, str | os.PathLike) and Path(truth).suffix.lower() == ".json":
        data = yaml.safe_load(Path(truth).read_text(encoding="utf-8"))
        tables = data.get("phase") if isinstance(data, dict) else None
        if not tables:
            raise ValueError(f"truth {str(truth)!r}: no 'phase' in this sidecar")
        return phase_per_channel(tables, channels=list(tables), name="truth sidecar phase")
    return phase_per_channel(truth, channels=list(channels), name="truth")


def _write_atomically(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def run_extraction(
    frames: list[Any], *, depth_mm: float | None, pixel_pitch_mm: float | None, calibration: Any,
    screen_radius_mm: float | None, beam_radius_mm: float | None, center: tuple[float, float] | None,
    coefficients: Mapping[str, ChannelCoefficients] | None, reference: Any, options: ExtractionOptions,
    exposure_times_s: Sequence[float] | None, dark: Any, flat: Any, medium: str | None, conditions: Any,
    truth: Any, out: str | os.PathLike[str] | None, plot: str | os.PathLike[str] | None,
    progress: bool,
) -> ExtractionResult:
    """:func:`phasecat.extract` once its keywords are read (see there)."""
    # what can be refused is refused before any frame is read
    slug = _medium(medium)
    measured_conditions = _conditions(conditions)
    rig = rig_calibration(calibration, depth_mm=depth_mm, pixel_pitch_mm=pixel_pitch_mm,
                          screen_radius_mm=screen_radius_mm, beam_radius_mm=beam_radius_mm,
                          beam_center_px=None if center is None else tuple(float(v) for v in center))
    models = truth_models(truth, [c.value for c in options.channels]) if truth is not None else None
    if exposure_times_s is not None and len(exposure_times_s) != len(frames):
        raise ValueError(f"exposure_times_s has {len(exposure_times_s)} values for {len(frames)} frames")
    result = extract_frame_set(frames, calibration=rig, options=options, coefficients=coefficients, dark=dark,
                               flat=flat, reference=reference, exposure_times_s=exposure_times_s, progress=progress)
    used: dict[Any, ChannelCoefficients] = dict(result.coefficients)
    used.update({k: v for k, v in (coefficients or {}).items()})
    for d in result.diagnostics:
        if d.channel not in used and d.coefficients_estimated is not None:
            used[d.channel] = d.coefficients_estimated
    result = result.model_copy(update={"medium": slug or result.medium, "conditions": measured_conditions})
    result.coefficients = used  # validated on assignment: channel letters become Channel keys
    if pixel_pitch_mm is not None and rig.mapping is not None:
        result.quality_flags.append(QualityFlag(
            code="pixel_pitch_ignored", severity="info",
            message=f"pixel_pitch_mm = {pixel_pitch_mm:g} was not used: the calibration's mapping places every "
            f"sample (local pitch {rig.mapping.pitch_center_mm:.4g} mm at the image centre)"))
    if out is not None:
        _write_atomically(Path(out), result.model_dump_json(indent=1) + "\n")
    if plot is not None:
        result.plot(plot, truth=models)
    return result
