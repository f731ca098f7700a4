"""Frames as the measurement sees them: the CFA mosaic (:class:`RawFrame`), linear images
(:class:`LinearFrame`), the channel names and the 2×2 Bayer patterns.

Both frame kinds answer the same questions (shape, channels, exposure time, black-subtracted values,
channel masks, saturation), so the extraction code need not care where a frame came from.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from phasecat.schemas import CHANNELS

#: Channel names in channel-index order (``channel_map`` values).
CHANNEL_INDEX: dict[str, int] = {c: i for i, c in enumerate(CHANNELS)}

#: Default white level of the synthetic 14-bit sensor.
WHITE_LEVEL_14BIT = 16383


# ---------------------------------------------------------------------------
# Frames
# ---------------------------------------------------------------------------


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class RawFrame:
    """One decoded CFA mosaic (raw DN, as the sensor wrote them).

    Attributes:
        cfa: uint16 (H, W) visible mosaic in DN (``raw_image_visible``), read-only.
        channel_map: int8 (H, W): 0 = R, 1 = G (G1 and G2 merged), 2 = B per sample.
        raw_colors: uint8 (H, W) LibRaw colour index per sample (index into ``color_desc``;
            keeps G1 and G2 apart for the per-colour black level).
        raw_black: float per LibRaw colour index (``black_level_per_channel``), DN.
        white_level: saturation level in DN (``white_level``).
        exposure_time_s: exposure time in seconds when the file or a sidecar says; else None.
        camera_model: camera name from the file (``UniqueCameraModel`` or Make + Model), or None.
        color_desc: LibRaw's colour letters, e.g. ``"RGBG"``.
        source: file name (or ``"<bytes>"``/``"<array>"``) for messages.
    """

    cfa: np.ndarray
    channel_map: np.ndarray
    raw_colors: np.ndarray
    raw_black: tuple[float, ...]
    white_level: float
    exposure_time_s: float | None = None
    camera_model: str | None = None
    color_desc: str = "RGBG"
    source: str = "<array>"
    metadata: Mapping[str, Any] = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.cfa.shape[0]), int(self.cfa.shape[1]))

    @property
    def channels(self) -> tuple[str, ...]:
        present = np.unique(self.channel_map)
        return tuple(CHANNELS[i] for i in present if 0 <= i < len(CHANNELS))

    @property
    def black_levels(self) -> dict[str, float]:
        """Mean black level per merged channel (G1 and G2 averaged when they differ), DN."""
        values: dict[str, list[float]] = {}
        for idx, letter in enumerate(self.color_desc):
            if letter in CHANNEL_INDEX and idx < len(self.raw_black):
                values.setdefault(letter, []).append(self.raw_black[idx])
        return {c: float(np.mean(v)) for c, v in values.items()}

    def black_per_sample(self) -> np.ndarray:
        """float32 (H, W) black level of every sample, DN."""
        lut = np.zeros(max(int(self.raw_colors.max()) + 1, len(self.raw_black)), np.float32)
        lut[: len(self.raw_black)] = self.raw_black
        return lut[self.raw_colors]

    def linear(self, channel: str | None = None, *, dtype: Any = np.float32) -> np.ndarray:
        """Black-subtracted values (H, W) in DN as ``dtype``; the whole mosaic (``channel`` is ignored:
        select samples with :meth:`channel_mask`)."""
        return (self.cfa.astype(dtype) - self.black_per_sample().astype(dtype, copy=False)).astype(
            dtype, copy=False
        )

    def channel_mask(self, channel: str) -> np.ndarray:
        """bool (H, W): the samples of ``channel`` ("R", "G" or "B")."""
        return self.channel_map == _channel_index(channel)

    def saturated(self, margin: float = 0.0) -> np.ndarray:
        """bool (H, W): samples at or above ``white_level − margin`` (DN)."""
        return self.cfa >= (self.white_level - margin)

    @property
    def white_linear(self) -> dict[str, float]:
        """Saturation level above black per channel, DN."""
        return {c: self.white_level - b for c, b in self.black_levels.items()}


@dataclass(frozen=True, eq=False)
class LinearFrame:
    """A linear image where every pixel carries every channel.

    Attributes:
        planes: float32 (H, W, C) linear values, read-only.
        channels: channel name of each plane ("R", "G", "B").
        white_level: value at which samples clip (1.0 for integer files read as float), or None.
        exposure_time_s: from the file's metadata or the caller, else None.
    """

    planes: np.ndarray
    channels: tuple[str, ...]
    white_level: float | None = None
    exposure_time_s: float | None = None
    camera_model: str | None = None
    source: str = "<array>"
    metadata: Mapping[str, Any] = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.planes.shape[0]), int(self.planes.shape[1]))

    def _plane_index(self, channel: str | None) -> int:
        if channel is None:
            if len(self.channels) != 1:
                raise ValueError(f"{self.source}: channel must be given for a {len(self.channels)}-channel image")
            return 0
        _channel_index(channel)
        try:
            return self.channels.index(channel)
        except ValueError:
            raise ValueError(
                f"{self.source}: channel {channel!r} not in image channels {list(self.channels)}"
            ) from None

    def linear(self, channel: str | None = None, *, dtype: Any = np.float32) -> np.ndarray:
        return self.planes[:, :, self._plane_index(channel)].astype(dtype, copy=False)

    def channel_mask(self, channel: str) -> np.ndarray:
        self._plane_index(channel)
        return np.ones(self.shape, dtype=bool)

    def saturated(self, margin: float = 0.0, channel: str | None = None) -> np.ndarray:
        """bool (H, W): samples at or above ``white_level − margin``; any channel when ``channel`` is None."""
        if self.white_level is None:
            return np.zeros(self.shape, dtype=bool)
        limit = self.white_level - margin
        if channel is None:
            return np.any(self.planes >= limit, axis=2)
        return self.linear(channel) >= limit


Frame = RawFrame | LinearFrame


def _channel_index(channel: str) -> int:
    try:
        return CHANNEL_INDEX[channel]
    except KeyError:
        raise ValueError(f"channel must be one of {list(CHANNELS)}, got {channel!r}") from None


# ---------------------------------------------------------------------------
# CFA patterns and black levels
# ---------------------------------------------------------------------------


def parse_cfa_pattern(pattern: str) -> np.ndarray:
    """``"RGGB"`` → int8 [[0, 1], [1, 2]] (2×2 Bayer, row-major; letters R, G, B)."""
    text = str(pattern).strip().upper()
    if len(text) != 4 or any(ch not in CHANNEL_INDEX for ch in text):
        raise ValueError(f"cfa_pattern must be 4 letters of R, G, B (row-major 2x2), got {pattern!r}")
    if sorted(text) != ["B", "G", "G", "R"]:
        raise ValueError(f"cfa_pattern must be a Bayer pattern (one R, two G, one B), got {pattern!r}")
    return np.array([CHANNEL_INDEX[ch] for ch in text], dtype=np.int8).reshape(2, 2)


def cfa_channel_map(pattern: str, height: int, width: int) -> np.ndarray:
    """int8 (height, width) channel index of every sample for a 2×2 Bayer pattern."""
    tile = parse_cfa_pattern(pattern)
    reps = (-(-height // 2), -(-width // 2))
    return np.ascontiguousarray(np.tile(tile, reps)[:height, :width])


def _black_per_channel(black_level: float | Mapping[str, float]) -> dict[str, float]:
    if isinstance(black_level, Mapping):
        missing = [c for c in CHANNELS if c not in black_level]
        if missing:
            raise ValueError(f"black_level needs a value for every channel, missing {missing}")
        out = {c: float(black_level[c]) for c in CHANNELS}
    else:
        out = {c: float(black_level) for c in CHANNELS}
    for c, v in out.items():
        if not (math.isfinite(v) and 0 <= v < 65535):
            raise ValueError(f"black_level[{c!r}] must be in [0, 65535) DN, got {v!r}")
    return out
