"""The sensor: :class:`SensorModel` (a linear Bayer sensor) and its exposures — :func:`expose`
(gain, exposure time, Poisson shot noise, Gaussian read noise, dark current, black level, rounding,
clipping at the white level), :func:`expose_bracket` and :func:`dark_frame`.

Sensor values are in DN.  A fixed seed gives identical frames; every frame draws from its own stream
(``SeedSequence(seed, spawn_key=(role, index))``: role 0 the bracket, 1 darks, 2 chessboards,
3 flat fields), so adding exposures to a bracket leaves the earlier frames unchanged.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..rawio import CHANNELS, WHITE_LEVEL_14BIT, cfa_channel_map, parse_cfa_pattern

# Mean signal above which a sample saturates for certain (multiples of the white level).
_SATURATION_CAP = 4.0


@dataclass(frozen=True)
class SensorModel:
    """A linear Bayer sensor.

    Attributes:
        gain: DN per unit irradiance·s (irradiance in power/mm²), the unknown gain of docs/physics.md §2.
        e_per_dn: conversion gain, photo-electrons per DN (sets the shot noise: var = DN/e_per_dn).
        read_noise_dn: Gaussian read noise, DN rms.
        black_level: DN, whole numbers, scalar or per channel.
        white_level: clipping level, DN (14 bit: 16383).
        dark_current_dn_per_s: mean dark signal rate, DN/s (with its own shot noise).
    """

    gain: float = 1.0
    e_per_dn: float = 3.0
    read_noise_dn: float = 2.0
    black_level: float | Mapping[str, float] = 512
    white_level: int = WHITE_LEVEL_14BIT
    dark_current_dn_per_s: float = 0.0
    cfa_pattern: str = "RGGB"
    camera_model: str = "Phasecat Synthetic 14-bit"

    def __post_init__(self) -> None:
        for name in ("gain", "e_per_dn"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v!r}")
        for name in ("read_noise_dn", "dark_current_dn_per_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be ≥ 0, got {v!r}")
        parse_cfa_pattern(self.cfa_pattern)
        blacks = self.black_levels()
        if not (0 < int(self.white_level) <= 65535) or self.white_level <= max(blacks.values()):
            raise ValueError(f"white_level must be in (black_level, 65535] DN, got {self.white_level!r}")

    def black_levels(self) -> dict[str, float]:
        if isinstance(self.black_level, Mapping):
            out = {c: float(self.black_level[c]) for c in CHANNELS if c in self.black_level}
            if set(out) != set(CHANNELS):
                raise ValueError(f"black_level needs R, G and B, got {sorted(self.black_level)}")
        else:
            out = {c: float(self.black_level) for c in CHANNELS}
        for c, v in out.items():
            if not (math.isfinite(v) and v >= 0 and v == round(v)):
                raise ValueError(f"black_level[{c!r}] must be a whole number of DN ≥ 0, got {v!r}")
        return out

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["black_level"] = self.black_levels()
        return d


def _frame_rng(seed: int | None, role: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(role, index)))


def expose(
    irradiance: np.ndarray,
    *,
    sensor: SensorModel,
    exposure_time_s: float,
    rng: np.random.Generator | int | None = 0,
) -> np.ndarray:
    """One exposure of an ideal irradiance map → uint16 CFA mosaic in DN.

    mean signal S = gain·E·t + dark·t (DN above black); photo-electrons ~ Poisson(S·e_per_dn);
    DN = round(black + electrons/e_per_dn + N(0, read²)), clipped to [0, white_level].
    So a flat field has mean S and variance S/e_per_dn + read² (before rounding: + 1/12).
    """
    e = np.asarray(irradiance, dtype=np.float64)
    if e.ndim != 2:
        raise ValueError(f"irradiance must be 2-D (height, width), got shape {e.shape}")
    if not np.isfinite(e).all() or (e < 0).any():
        raise ValueError("irradiance must be finite and ≥ 0 everywhere")
    if not (math.isfinite(exposure_time_s) and exposure_time_s > 0):
        raise ValueError(f"exposure_time_s must be positive, got {exposure_time_s!r}")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    signal = e * (sensor.gain * exposure_time_s)
    signal += sensor.dark_current_dn_per_s * exposure_time_s
    # Anything whose mean is far above full scale saturates for certain: cap it (Poisson of huge λ is waste).
    np.minimum(signal, _SATURATION_CAP * sensor.white_level, out=signal)
    electrons = gen.poisson(signal * sensor.e_per_dn).astype(np.float32)
    dn = electrons * np.float32(1.0 / sensor.e_per_dn)
    if sensor.read_noise_dn > 0:
        dn += gen.standard_normal(dn.shape, dtype=np.float32) * np.float32(sensor.read_noise_dn)
    blacks = sensor.black_levels()
    lut = np.array([blacks[c] for c in CHANNELS], dtype=np.float32)
    dn += lut[cfa_channel_map(sensor.cfa_pattern, *dn.shape)]
    np.rint(dn, out=dn)
    np.clip(dn, 0, sensor.white_level, out=dn)
    return dn.astype(np.uint16)


def expose_bracket(
    irradiance: np.ndarray,
    *,
    sensor: SensorModel,
    exposure_times_s: Sequence[float],
    seed: int | None = 0,
    on_frame: Callable[[int], None] | None = None,
) -> list[np.ndarray]:
    """The same scene at several exposure times, independent noise per frame (stream (0, i));
    ``on_frame(i)`` is called once frame ``i`` is exposed."""
    if len(exposure_times_s) == 0:
        raise ValueError("exposure_times_s is empty")
    frames = []
    for i, t in enumerate(exposure_times_s):
        frames.append(expose(irradiance, sensor=sensor, exposure_time_s=float(t), rng=_frame_rng(seed, 0, i)))
        if on_frame is not None:
            on_frame(i)
    return frames


def dark_frame(
    sensor: SensorModel,
    *,
    width: int,
    height: int,
    exposure_time_s: float,
    seed: int | None = 0,
    index: int = 0,
) -> np.ndarray:
    """A dark frame: black level + dark current·t (with shot noise) + read noise (stream (1, index))."""
    zero = np.zeros((int(height), int(width)))
    return expose(zero, sensor=sensor, exposure_time_s=exposure_time_s, rng=_frame_rng(seed, 1, index))
