"""Reading frames: RAW files through LibRaw (:func:`read_raw`), linear TIFF/EXR/PNG through
OpenImageIO (:func:`read_linear_image`), NumPy arrays (:func:`frame_from_array`), and
:func:`load_frame`, which picks the right one.

rawpy and OpenImageIO are imported inside the functions: nothing is initialised at import time, so a
forking worker (Celery prefork) initialises them per process (rawpy#265).
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
from collections.abc import Mapping, Sequence
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from .frames import (
    CHANNEL_INDEX,
    CHANNELS,
    Frame,
    LinearFrame,
    RawFrame,
    _black_per_channel,
    _channel_index,
    _readonly,
    cfa_channel_map,
    parse_cfa_pattern,
)
from .tags import TAG_EXPOSURE_TIME, TAG_MAKE, TAG_MODEL, TAG_UNIQUE_CAMERA_MODEL

# The package's logger name, as before the package was split: logging configuration keeps applying.
log = logging.getLogger(__package__)

#: File extensions read through OpenImageIO rather than LibRaw.
LINEAR_IMAGE_EXTENSIONS = frozenset({".tif", ".tiff", ".exr", ".png", ".hdr", ".pfm"})


# ---------------------------------------------------------------------------
# RAW reading (LibRaw through rawpy)
# ---------------------------------------------------------------------------


def _source_name(source: object) -> str:
    if isinstance(source, (str, os.PathLike)):
        return os.fspath(source)
    if isinstance(source, (bytes, bytearray, memoryview)):
        return "<bytes>"
    return getattr(source, "name", None) or f"<{type(source).__name__}>"


def _tiff_metadata(data: bytes | str | os.PathLike[str]) -> dict[str, Any]:
    """Exact exposure time and camera names from TIFF-based RAW containers (DNG, NEF, CR2, ARW…).

    LibRaw hands the exposure time over as float32; the TIFF rational is exact.
    Anything that is not TIFF-based gives ``{}``.
    """
    import tifffile

    out: dict[str, Any] = {}
    try:
        handle: Any = io.BytesIO(data) if isinstance(data, (bytes, bytearray)) else data
        with tifffile.TiffFile(handle) as tif:
            tags = tif.pages.first.tags
            exif = tags.get("ExifTag")
            exif_dict = exif.value if exif is not None and isinstance(exif.value, dict) else {}
            exposure = tags.get(TAG_EXPOSURE_TIME)
            value = exposure.value if exposure is not None else exif_dict.get("ExposureTime")
            if value is not None:
                if isinstance(value, tuple) and len(value) == 2 and value[1]:
                    out["exposure_time_s"] = float(Fraction(int(value[0]), int(value[1])))
                elif isinstance(value, (int, float)):
                    out["exposure_time_s"] = float(value)
            for code, key in (
                (TAG_UNIQUE_CAMERA_MODEL, "unique_camera_model"),
                (TAG_MAKE, "make"),
                (TAG_MODEL, "model"),
            ):
                tag = tags.get(code)
                if tag is not None and isinstance(tag.value, str) and tag.value.strip():
                    out[key] = tag.value.strip()
    except Exception as exc:  # noqa: BLE001 - not TIFF-based, or odd tags: LibRaw still decides
        log.debug("no TIFF metadata from %s: %s", _source_name(data), exc)
    return out


def _sidecar_exposure(sidecar: str | os.PathLike[str] | Mapping[str, Any] | None, name: str) -> float | None:
    """Exposure time from a JSON sidecar: ``exposure_time_s``, or the entry of ``frames`` whose
    ``file`` matches ``name`` (the layout :func:`phasecat.pipelines.synth.write_frame_set` writes)."""
    if sidecar is None:
        return None
    if isinstance(sidecar, Mapping):
        doc: Any = sidecar
    else:
        try:
            doc = json.loads(Path(sidecar).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"sidecar {os.fspath(sidecar)!r} is not readable JSON: {exc}") from exc
    if isinstance(doc.get("exposure_time_s"), (int, float)):
        return float(doc["exposure_time_s"])
    base = os.path.basename(name)
    for entry in doc.get("frames", []) or []:
        if isinstance(entry, Mapping) and os.path.basename(str(entry.get("file", ""))) == base:
            t = entry.get("exposure_time_s")
            if isinstance(t, (int, float)):
                return float(t)
    return None


def read_raw(
    source: str | os.PathLike[str] | bytes | bytearray,
    *,
    sidecar: str | os.PathLike[str] | Mapping[str, Any] | None = None,
    exposure_time_s: float | None = None,
) -> RawFrame:
    """Decode a RAW file (DNG, NEF, CR2, ARW…, whatever LibRaw reads) once into a :class:`RawFrame`.

    Args:
        source: path or the file's bytes.
        sidecar: optional JSON sidecar (path or parsed mapping) consulted when the file has no
            exposure time.
        exposure_time_s: overrides the file's exposure time (s) when given.

    Raises:
        ValueError: naming the file, for a missing, truncated, corrupt or unsupported file, or a
            sensor whose colours are not R, G, B.
    """
    import rawpy

    name = _source_name(source)
    if isinstance(source, (bytes, bytearray, memoryview)):
        data: bytes | str = bytes(source)
    else:
        path = os.fspath(source)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"RAW file not found: {path!r}")
        data = path
    try:
        raw = rawpy.imread(io.BytesIO(data)) if isinstance(data, bytes) else rawpy.imread(data)
    except rawpy.LibRawFileUnsupportedError as exc:
        raise ValueError(f"{name} is not a RAW/DNG frame (LibRaw: unsupported format); give camera "
                         "RAW files (DNG, NEF, CR2, ARW…) or linear TIFF/EXR/PNG images") from exc
    except (rawpy.LibRawError, OSError) as exc:
        raise ValueError(f"{name}: cannot open RAW file (truncated or corrupt?): {exc}") from exc
    try:
        with raw:
            try:
                cfa = np.array(raw.raw_image_visible, dtype=np.uint16, copy=True)
                raw_colors = np.array(raw.raw_colors_visible, dtype=np.uint8, copy=True)
            except (rawpy.LibRawError, OSError) as exc:
                raise ValueError(f"{name}: RAW data cannot be decoded (truncated or corrupt?): {exc}") from exc
            color_desc = raw.color_desc.decode("ascii", "replace")
            raw_black = tuple(float(b) for b in raw.black_level_per_channel)
            white = float(raw.white_level)
            shutter = float(raw.other.shutter_speed)
    except rawpy.LibRawError as exc:
        raise ValueError(f"{name}: RAW data cannot be decoded (truncated or corrupt?): {exc}") from exc

    if cfa.ndim != 2 or cfa.size == 0:
        raise ValueError(f"{name}: RAW image is not a 2-D CFA mosaic (shape {cfa.shape})")
    # Map LibRaw colour indices to R/G/B (G1 and G2 → G); anything else is not a sensor we measure with.
    lut = np.full(256, -1, dtype=np.int8)
    for idx, letter in enumerate(color_desc):
        if letter in CHANNEL_INDEX:
            lut[idx] = CHANNEL_INDEX[letter]
    channel_map = lut[raw_colors]
    if (channel_map < 0).any():
        raise ValueError(
            f"{name}: colour filter array {color_desc!r} has colours other than R, G, B; not supported"
        )

    meta = _tiff_metadata(data)
    exposure = exposure_time_s
    if exposure is None:
        exposure = meta.get("exposure_time_s")
    if exposure is None and shutter > 0 and math.isfinite(shutter):
        exposure = shutter
    if exposure is None:
        exposure = _sidecar_exposure(sidecar, name)
    if exposure is not None and not (math.isfinite(exposure) and exposure > 0):
        raise ValueError(f"{name}: exposure time must be positive and finite, got {exposure!r} s")
    camera = meta.get("unique_camera_model") or (
        " ".join(v for v in (meta.get("make"), meta.get("model")) if v) or None
    )
    return RawFrame(
        cfa=_readonly(cfa),
        channel_map=_readonly(channel_map),
        raw_colors=_readonly(raw_colors),
        raw_black=raw_black,
        white_level=white,
        exposure_time_s=exposure,
        camera_model=camera,
        color_desc=color_desc,
        source=name,
        metadata=meta,
    )


# ---------------------------------------------------------------------------
# Linear images (OpenImageIO) and arrays
# ---------------------------------------------------------------------------


def _map_planes(
    planes: np.ndarray, names: Sequence[str], channels: Sequence[str], source: str
) -> tuple[np.ndarray, tuple[str, ...]]:
    """Pick R, G, B planes: by name when the file names them, else one channel → every requested
    channel, three or more → R, G, B in order."""
    for c in channels:
        _channel_index(c)
    n = planes.shape[2]
    upper = [str(nm).upper() for nm in names]
    if n >= 3 and all(c in upper for c in CHANNELS):
        order = [upper.index(c) for c in channels]
    elif n >= 3:
        order = [CHANNEL_INDEX[c] for c in channels]
    elif n in (1, 2):  # grey, or grey + alpha
        order = [0] * len(channels)
    else:
        raise ValueError(f"{source}: image has {n} channels; expected 1 (grey) or 3+ (R, G, B)")
    return np.ascontiguousarray(planes[:, :, order]), tuple(channels)


def _check_finite(planes: np.ndarray, source: str) -> None:
    bad = ~np.isfinite(planes)
    if bad.any():
        i, j, k = np.argwhere(bad)[0]
        raise ValueError(
            f"{source}: {int(bad.sum())} pixel value(s) are NaN or infinite (first at row {i}, column {j}, "
            f"plane {k}: {planes[i, j, k]!r})"
        )


def read_linear_image(
    path: str | os.PathLike[str],
    *,
    channels: Sequence[str] = CHANNELS,
    exposure_time_s: float | None = None,
) -> LinearFrame:
    """Read a linear TIFF/EXR/PNG through OpenImageIO.

    One channel (grey) becomes every requested channel; an RGB(A) image maps R, G, B (by channel
    name when the file has names).  Integer files are read as float in [0, 1] and clip at 1.0;
    float files do not clip.  No colour transform is applied: the file must already be linear.

    Raises:
        ValueError: naming the file, for an unreadable, truncated or corrupt file, or NaN/Inf pixels.
    """
    import OpenImageIO as oiio

    name = os.fspath(path)
    if not os.path.isfile(name):
        raise FileNotFoundError(f"image file not found: {name!r}")
    inp = oiio.ImageInput.open(name)
    if inp is None:
        raise ValueError(f"{name}: cannot open image (unsupported or corrupt): {oiio.geterror()}")
    try:
        spec = inp.spec()
        pixels = inp.read_image(0, 0, 0, spec.nchannels, "float")
        err = inp.geterror()
    finally:
        inp.close()
    if pixels is None or err:
        raise ValueError(f"{name}: cannot read image pixels (truncated or corrupt?): {err or oiio.geterror()}")
    planes = np.asarray(pixels, dtype=np.float32)
    if planes.ndim == 2:
        planes = planes[:, :, None]
    if planes.ndim != 3 or planes.shape[0] == 0 or planes.shape[1] == 0:
        raise ValueError(f"{name}: unexpected image shape {planes.shape}")
    _check_finite(planes, name)
    mapped, chans = _map_planes(planes, list(spec.channelnames), channels, name)
    is_float = spec.format.basetype in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)
    exposure = exposure_time_s
    if exposure is None:
        t = spec.getattribute("ExposureTime")
        if isinstance(t, (int, float)) and t > 0:
            exposure = float(t)
    meta = {
        "format": str(spec.format),
        "colorspace": spec.getattribute("oiio:ColorSpace"),
        "channel_names": list(spec.channelnames),
    }
    camera = spec.getattribute("Model")
    return LinearFrame(
        planes=_readonly(mapped),
        channels=chans,
        white_level=None if is_float else 1.0,
        exposure_time_s=exposure,
        camera_model=camera if isinstance(camera, str) and camera else None,
        source=name,
        metadata=meta,
    )


def frame_from_array(
    array: np.ndarray,
    *,
    cfa_pattern: str | None = None,
    black_level: float | Mapping[str, float] = 0.0,
    white_level: float | None = None,
    exposure_time_s: float | None = None,
    channels: Sequence[str] = CHANNELS,
    source: str = "<array>",
) -> Frame:
    """Wrap a NumPy array as a frame.

    With ``cfa_pattern`` (e.g. ``"RGGB"``) a 2-D array is a CFA mosaic in DN → :class:`RawFrame`
    (``black_level`` scalar or per channel, ``white_level`` default: the dtype's maximum for integers,
    16383 otherwise).  Without it, (H, W) or (H, W, 1) is grey and (H, W, 3+) is R, G, B →
    :class:`LinearFrame`.

    Raises:
        ValueError: for NaN/Inf, negative mosaic values, or a shape that fits neither.
    """
    a = np.asarray(array)
    if a.dtype.kind not in "uif" or a.size == 0:
        raise ValueError(f"{source}: array must be a non-empty numeric array, got dtype {a.dtype} shape {a.shape}")
    if cfa_pattern is not None:
        if a.ndim != 2:
            raise ValueError(f"{source}: a CFA mosaic must be 2-D, got shape {a.shape}")
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise ValueError(f"{source}: mosaic has NaN or infinite values")
        if a.min() < 0 or a.max() > 65535:
            raise ValueError(f"{source}: mosaic values must lie in [0, 65535] DN, got [{a.min()}, {a.max()}]")
        cfa = np.rint(a).astype(np.uint16) if a.dtype.kind == "f" else a.astype(np.uint16)
        chmap = cfa_channel_map(cfa_pattern, *cfa.shape)
        pattern = parse_cfa_pattern(cfa_pattern)
        blacks = _black_per_channel(black_level)
        # Synthesise LibRaw-style colour indices: R=0, G1=1, B=2, G2=3 ("RGBG").
        raw_colors = chmap.astype(np.uint8)
        g_rows = [(r, c) for r in range(2) for c in range(2) if pattern[r, c] == 1]
        r2, c2 = g_rows[1]
        raw_colors[r2::2, c2::2] = 3
        if white_level is None:
            white_level = float(np.iinfo(a.dtype).max) if a.dtype.kind in "ui" and a.itemsize == 2 else 16383.0
        return RawFrame(
            cfa=_readonly(np.ascontiguousarray(cfa)),
            channel_map=_readonly(chmap),
            raw_colors=_readonly(raw_colors),
            raw_black=(blacks["R"], blacks["G"], blacks["B"], blacks["G"]),
            white_level=float(white_level),
            exposure_time_s=exposure_time_s,
            color_desc="RGBG",
            source=source,
        )
    planes = a.astype(np.float32, copy=False)
    if planes.ndim == 2:
        planes = planes[:, :, None]
    if planes.ndim != 3:
        raise ValueError(f"{source}: image array must be (H, W) or (H, W, C), got shape {a.shape}")
    _check_finite(planes, source)
    mapped, chans = _map_planes(planes, [], channels, source)
    return LinearFrame(
        planes=_readonly(mapped),
        channels=chans,
        white_level=white_level,
        exposure_time_s=exposure_time_s,
        source=source,
    )


def load_frame(
    source: str | os.PathLike[str] | bytes | bytearray | np.ndarray | RawFrame | LinearFrame,
    *,
    channels: Sequence[str] = CHANNELS,
    exposure_time_s: float | None = None,
    sidecar: str | os.PathLike[str] | Mapping[str, Any] | None = None,
) -> Frame:
    """Any supported input → a frame: frames pass through, arrays are linear images, bytes are RAW,
    paths go to OpenImageIO for TIFF/EXR/PNG/HDR and to LibRaw otherwise."""
    if isinstance(source, (RawFrame, LinearFrame)):
        return source
    if isinstance(source, np.ndarray):
        return frame_from_array(source, channels=channels, exposure_time_s=exposure_time_s)
    if isinstance(source, (bytes, bytearray)):
        return read_raw(source, sidecar=sidecar, exposure_time_s=exposure_time_s)
    suffix = Path(os.fspath(source)).suffix.lower()
    if suffix in LINEAR_IMAGE_EXTENSIONS:
        return read_linear_image(source, channels=channels, exposure_time_s=exposure_time_s)
    return read_raw(source, sidecar=sidecar, exposure_time_s=exposure_time_s)
