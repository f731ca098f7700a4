"""Writing an uncompressed CFA DNG that LibRaw reads back bit-exactly (:func:`write_dng`, through
tifffile): the synthetic frames of :mod:`phasecat.pipelines.synth`."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from .frames import CHANNELS, WHITE_LEVEL_14BIT, _black_per_channel, parse_cfa_pattern
from .tags import (
    ILLUMINANT_D65,
    PHOTOMETRIC_CFA,
    TAG_AS_SHOT_NEUTRAL,
    TAG_BLACK_LEVEL,
    TAG_BLACK_LEVEL_REPEAT_DIM,
    TAG_CALIBRATION_ILLUMINANT_1,
    TAG_CFA_LAYOUT,
    TAG_CFA_PATTERN,
    TAG_CFA_PLANE_COLOR,
    TAG_CFA_REPEAT_PATTERN_DIM,
    TAG_COLOR_MATRIX_1,
    TAG_DNG_BACKWARD_VERSION,
    TAG_DNG_VERSION,
    TAG_EXPOSURE_TIME,
    TAG_ISO_SPEED,
    TAG_MAKE,
    TAG_MODEL,
    TAG_UNIQUE_CAMERA_MODEL,
    TAG_WHITE_LEVEL,
)

# LibRaw refuses frames smaller than this in either direction (dcraw heritage).
MIN_RAW_SIZE = 22


def _rational(value: float, max_den: int = 1_000_000) -> tuple[int, int]:
    f = Fraction(value).limit_denominator(max_den)
    return int(f.numerator), int(f.denominator)


def write_dng(
    path: str | os.PathLike[str],
    cfa: np.ndarray,
    *,
    cfa_pattern: str = "RGGB",
    black_level: float | Mapping[str, float] = 512.0,
    white_level: int = WHITE_LEVEL_14BIT,
    exposure_time_s: float | None = None,
    camera_model: str = "Phasecat Synthetic",
    make: str = "Phasecat",
    iso: int | None = None,
    color_matrix: Sequence[float] | None = None,
    as_shot_neutral: Sequence[float] = (1.0, 1.0, 1.0),
    description: str | None = None,
) -> Path:
    """Write an uncompressed 16-bit CFA DNG (DNG 1.4, backward 1.1) that LibRaw reads bit-exactly.

    Args:
        cfa: uint16 (H, W) mosaic in DN, H and W ≥ 22 (LibRaw's minimum).
        cfa_pattern: 2×2 Bayer pattern, row-major (``RGGB``, ``BGGR``, ``GRBG``, ``GBRG``).
        black_level: DN, scalar or per channel (written per CFA position, BlackLevelRepeatDim 2×2).
        white_level: DN (16383 for a 14-bit sensor).
        exposure_time_s: seconds, written as the ExposureTime rational.
        color_matrix: ColorMatrix1 (XYZ → camera, 9 values); identity by default — the measurement
            never colour-converts, the tag only has to exist.

    Returns:
        The path written.
    """
    import tifffile

    a = np.asarray(cfa)
    if a.ndim != 2:
        raise ValueError(f"cfa must be a 2-D mosaic, got shape {a.shape}")
    if a.dtype != np.uint16:
        raise ValueError(f"cfa must be uint16, got {a.dtype}")
    if a.shape[0] < MIN_RAW_SIZE or a.shape[1] < MIN_RAW_SIZE:
        raise ValueError(f"cfa must be at least {MIN_RAW_SIZE}x{MIN_RAW_SIZE} samples for LibRaw, got {a.shape}")
    pattern = parse_cfa_pattern(cfa_pattern)
    blacks = _black_per_channel(black_level)
    if not (0 < int(white_level) <= 65535) or int(white_level) <= max(blacks.values()):
        raise ValueError(f"white_level must be in (black_level, 65535] DN, got {white_level!r}")
    for c, v in blacks.items():
        if v != round(v):
            raise ValueError(f"black_level[{c!r}] must be a whole number of DN (LibRaw keeps integers), got {v!r}")
    # Black level per CFA position (row-major over the 2×2 repeat).
    black_pos = [int(blacks[CHANNELS[int(ch)]]) for ch in pattern.ravel()]
    matrix = list(color_matrix) if color_matrix is not None else [1, 0, 0, 0, 1, 0, 0, 0, 1]
    if len(matrix) != 9:
        raise ValueError(f"color_matrix must have 9 values, got {len(matrix)}")
    if len(as_shot_neutral) != 3:
        raise ValueError(f"as_shot_neutral must have 3 values, got {len(as_shot_neutral)}")

    def flat(pairs: Sequence[tuple[int, int]]) -> tuple[int, ...]:
        return tuple(v for p in pairs for v in p)

    extratags: list[tuple[int, str, int, Any, bool]] = [
        (TAG_MAKE, "s", 0, make, True),
        (TAG_MODEL, "s", 0, camera_model, True),
        (TAG_CFA_REPEAT_PATTERN_DIM, "H", 2, (2, 2), True),
        (TAG_CFA_PATTERN, "B", 4, tuple(int(v) for v in pattern.ravel()), True),
        (TAG_DNG_VERSION, "B", 4, (1, 4, 0, 0), True),
        (TAG_DNG_BACKWARD_VERSION, "B", 4, (1, 1, 0, 0), True),
        (TAG_UNIQUE_CAMERA_MODEL, "s", 0, camera_model, True),
        (TAG_CFA_PLANE_COLOR, "B", 3, (0, 1, 2), True),
        (TAG_CFA_LAYOUT, "H", 1, 1, True),  # rectangular
        (TAG_BLACK_LEVEL_REPEAT_DIM, "H", 2, (2, 2), True),
        (TAG_BLACK_LEVEL, "I", 4, tuple(black_pos), True),
        (TAG_WHITE_LEVEL, "I", 1, int(white_level), True),
        (TAG_COLOR_MATRIX_1, "2i", 9, flat([_rational(float(v), 10000) for v in matrix]), True),
        (TAG_AS_SHOT_NEUTRAL, "2I", 3, flat([_rational(float(v), 10000) for v in as_shot_neutral]), True),
        (TAG_CALIBRATION_ILLUMINANT_1, "H", 1, ILLUMINANT_D65, True),
    ]
    if exposure_time_s is not None:
        if not (math.isfinite(exposure_time_s) and exposure_time_s > 0):
            raise ValueError(f"exposure_time_s must be positive, got {exposure_time_s!r}")
        extratags.append((TAG_EXPOSURE_TIME, "2I", 1, _rational(exposure_time_s), True))
    if iso is not None:
        extratags.append((TAG_ISO_SPEED, "H", 1, int(iso), True))
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tifffile.imwrite(
        out,
        np.ascontiguousarray(a),
        photometric=PHOTOMETRIC_CFA,
        subfiletype=0,
        software="phasecat",
        description=description,
        metadata=None,
        extratags=extratags,
    )
    return out
