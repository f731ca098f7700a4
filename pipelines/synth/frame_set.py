"""One synthetic capture as frames plus the truth behind them (:class:`SynthFrameSet`), and
writing it out: DNG files and the JSON sidecar (:func:`write_frame_set`)."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._hashing import file_sha256
from ..rawio import write_dng
from .sensor import SensorModel


@dataclass(frozen=True, eq=False)
class SynthFrameSet:
    """Frames of one synthetic capture and the truth behind them.

    Attributes:
        frames: uint16 CFA mosaics, one per exposure time.
        exposure_times_s: seconds, as ``frames``.
        darks: dark frames (one per exposure time) or empty.
        irradiance: float64 ideal pixel-averaged irradiance (power/mm²) per sample.
        sensor: the sensor that exposed them.
        truth: JSON-serialisable dictionary (see :func:`synthesize_campaign_frame`).
    """

    frames: list[np.ndarray]
    exposure_times_s: list[float]
    darks: list[np.ndarray]
    irradiance: np.ndarray
    sensor: SensorModel
    truth: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class WrittenFrameSet:
    """The files :func:`write_frame_set` wrote: signal frames and dark frames (as in the frame set),
    and the JSON sidecar."""

    frames: list[Path]
    darks: list[Path]
    sidecar: Path


def write_frame_set(out: str | os.PathLike[str], frame_set: SynthFrameSet) -> WrittenFrameSet:
    """Write the frames as DNG plus a JSON sidecar with the truth.

    ``out`` is a file name ``NAME.dng`` (one exposure → ``NAME.dng``; several → ``NAME_e0.dng``,
    ``NAME_e1.dng``…; darks ``NAME_dark.dng`` / ``NAME_dark_e0.dng``…; sidecar ``NAME.json``) or a
    directory (``frame`` is the name).  The sidecar lists every file with its exposure time and sha256.
    """
    target = Path(out)
    if target.suffix.lower() == ".dng":
        directory, stem = target.parent, target.stem
    else:
        directory, stem = target, "frame"
    directory.mkdir(parents=True, exist_ok=True)
    sensor = frame_set.sensor
    n = len(frame_set.frames)
    blacks = sensor.black_levels()

    def write(kind: str, i: int, cfa: np.ndarray, t: float) -> Path:
        suffix = ("" if n == 1 else f"_e{i}")
        path = directory / f"{stem}{'_dark' if kind == 'dark' else ''}{suffix}.dng"
        write_dng(path, cfa, cfa_pattern=sensor.cfa_pattern, black_level=blacks,
                  white_level=sensor.white_level, exposure_time_s=t, camera_model=sensor.camera_model)
        return path

    frames = [write("signal", i, f, t) for i, (f, t) in enumerate(zip(frame_set.frames,
                                                                      frame_set.exposure_times_s, strict=True))]
    darks = [write("dark", i, f, t) for i, (f, t) in enumerate(zip(frame_set.darks,
                                                                   frame_set.exposure_times_s, strict=False))]
    truth = dict(frame_set.truth)
    truth["frames"] = [
        {"file": p.name, "exposure_time_s": t, "role": "signal", "sha256": file_sha256(p)}
        for p, t in zip(frames, frame_set.exposure_times_s, strict=True)
    ]
    truth["darks"] = [
        {"file": p.name, "exposure_time_s": t, "role": "dark", "sha256": file_sha256(p)}
        for p, t in zip(darks, frame_set.exposure_times_s, strict=False)
    ]
    sidecar = directory / f"{stem}.json"
    sidecar.write_text(json.dumps(truth, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    return WrittenFrameSet(frames=frames, darks=darks, sidecar=sidecar)
