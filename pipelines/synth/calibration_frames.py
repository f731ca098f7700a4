"""Calibration frames seen through a camera (lens distortion, tilt, vignetting): a chessboard
lying on the screen (:func:`render_chessboard`, :func:`synthesize_chessboard_frame`) and a flat
field (:func:`synthesize_flat_frame`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..rawio import WHITE_LEVEL_14BIT
from .frame_set import SynthFrameSet
from .irradiance import _ROW_BLOCK, _camera_grid
from .sensor import SensorModel, _frame_rng, expose


def render_chessboard(
    camera: Any,
    *,
    pattern: tuple[int, int],
    square_mm: float,
    origin_mm: tuple[float, float] = (0.0, 0.0),
    angle_deg: float = 0.0,
    white: float = 0.85,
    black: float = 0.05,
    background: float = 0.5,
    supersample: int = 8,
) -> np.ndarray:
    """Relative radiance (0…1) that ``camera`` records of a chessboard lying on the screen, times
    vignetting: ``pattern`` = inner corners (columns, rows), so (columns + 1) × (rows + 1) squares,
    with a white margin of one square; corner (i, j) of the inner grid lies at
    origin + R(angle)·(i, j)·square_mm.  Outside the board the screen shows ``background``."""
    cols, rows_n = (int(p) for p in pattern)
    if cols < 2 or rows_n < 2:
        raise ValueError(f"pattern must have at least 2x2 inner corners, got {pattern!r}")
    if not (math.isfinite(square_mm) and square_mm > 0):
        raise ValueError(f"square_mm must be positive, got {square_mm!r}")
    ca, sa = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    ox, oy = (float(v) for v in origin_mm)
    offs = (np.arange(supersample) + 0.5) / supersample - 0.5
    out = np.zeros((camera.height, camera.width))
    vig = np.zeros((camera.height, camera.width))
    for r0 in range(0, camera.height, _ROW_BLOCK // 4):
        rr = np.arange(r0, min(camera.height, r0 + _ROW_BLOCK // 4))
        u, v, XY, vg = _camera_grid(camera, rr)
        vig[rr] = vg
        # a pixel's footprint is the affine image of its square (the mapping's scale ≫ a pixel)
        J = camera.jacobian(u, v)
        acc = np.zeros(u.shape)
        for dv in offs:
            for du in offs:
                X = XY[..., 0] + J[..., 0, 0] * du + J[..., 0, 1] * dv - ox
                Y = XY[..., 1] + J[..., 1, 0] * du + J[..., 1, 1] * dv - oy
                # board coordinates in squares; inner corner (0, 0) at the origin
                bx = (ca * X + sa * Y) / square_mm
                by = (-sa * X + ca * Y) / square_mm
                inside = (bx >= -1) & (bx < cols) & (by >= -1) & (by < rows_n)
                margin = (bx >= -2) & (bx < cols + 1) & (by >= -2) & (by < rows_n + 1)
                dark = ((np.floor(bx).astype(np.int64) + np.floor(by).astype(np.int64)) % 2) == 0
                acc += np.where(inside, np.where(dark, black, white), np.where(margin, white, background))
        out[rr] = acc / supersample**2
    return out * vig


def synthesize_chessboard_frame(
    camera: Any,
    *,
    pattern: tuple[int, int] = (11, 8),
    square_mm: float = 15.0,
    origin_mm: tuple[float, float] | None = None,
    angle_deg: float = 1.5,
    exposure_s: float = 1 / 25,
    seed: int | None = 0,
    e_per_dn: float = 3.0,
    read_noise_dn: float = 2.0,
    black_level: float = 512,
    white_level: int = WHITE_LEVEL_14BIT,
    cfa_pattern: str = "RGGB",
    camera_model: str = "Phasecat Synthetic 14-bit",
) -> SynthFrameSet:
    """A RAW frame of a chessboard lying on the screen, seen through ``camera`` (lit evenly; the
    white squares at 60 % of full scale before vignetting).  ``origin_mm`` None centres the board
    on the screen point the camera's axis meets.  The truth holds the camera and the board."""
    cols, rows_n = (int(p) for p in pattern)
    if origin_mm is None:
        sx, sy = camera.screen_center_mm
        ca, sa = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
        hx, hy = 0.5 * (cols - 1) * square_mm, 0.5 * (rows_n - 1) * square_mm
        origin_mm = (sx - (ca * hx - sa * hy), sy - (sa * hx + ca * hy))
    radiance = render_chessboard(camera, pattern=(cols, rows_n), square_mm=square_mm, origin_mm=origin_mm,
                                 angle_deg=angle_deg)
    probe = SensorModel(black_level=black_level, white_level=white_level, cfa_pattern=cfa_pattern)
    full = white_level - max(probe.black_levels().values())
    gain = 0.6 * full / (0.85 * exposure_s)
    sensor = SensorModel(gain=gain, e_per_dn=e_per_dn, read_noise_dn=read_noise_dn, black_level=black_level,
                         white_level=white_level, cfa_pattern=cfa_pattern, camera_model=camera_model)
    frame = expose(radiance, sensor=sensor, exposure_time_s=exposure_s, rng=_frame_rng(seed, 2, 0))
    truth = {
        "kind": "phasecat-synthetic-chessboard", "version": 1,
        "camera": camera.to_dict(),
        "board": {"pattern": [cols, rows_n], "square_mm": float(square_mm), "origin_mm": list(origin_mm),
                  "angle_deg": float(angle_deg)},
        "sensor": sensor.to_dict(),
        "geometry": {"width": camera.width, "height": camera.height, "cfa_pattern": cfa_pattern,
                     "pixel_convention": "pixel centres at integer (x = column, y = row) coordinates"},
    }
    return SynthFrameSet(frames=[frame], exposure_times_s=[float(exposure_s)], darks=[], irradiance=radiance,
                         sensor=sensor, truth=truth)


def synthesize_flat_frame(
    camera: Any,
    *,
    level: float = 0.5,
    exposure_s: float = 1 / 25,
    frames: int = 1,
    seed: int | None = 0,
    e_per_dn: float = 3.0,
    read_noise_dn: float = 2.0,
    black_level: float = 512,
    white_level: int = WHITE_LEVEL_14BIT,
    cfa_pattern: str = "RGGB",
) -> np.ndarray:
    """A flat field through ``camera``: an evenly lit screen at ``level`` of full scale (before
    vignetting), the mean of ``frames`` exposures (less noise), as a uint16 CFA mosaic."""
    u, v = np.meshgrid(np.arange(camera.width, dtype=float), np.arange(camera.height, dtype=float))
    vig = camera.vignetting_factor(u, v)
    probe = SensorModel(black_level=black_level, white_level=white_level, cfa_pattern=cfa_pattern)
    full = white_level - max(probe.black_levels().values())
    sensor = SensorModel(gain=level * full / exposure_s, e_per_dn=e_per_dn, read_noise_dn=read_noise_dn,
                         black_level=black_level, white_level=white_level, cfa_pattern=cfa_pattern)
    acc = np.zeros(vig.shape)
    for i in range(frames):
        acc += expose(vig, sensor=sensor, exposure_time_s=exposure_s, rng=_frame_rng(seed, 3, i))
    return np.asarray(np.clip(np.rint(acc / frames), 0, white_level), dtype=np.uint16)
