"""Camera frames in, camera frames out: RAW files (LibRaw), linear images (OpenImageIO), DNG writing.

Measurement works on the **CFA mosaic directly** (docs/physics.md §4): every sample
keeps its own colour and its own pixel position, with no demosaicing, gamma,
white balance or auto-brightness.  :func:`read_raw` decodes a RAW container
once into a :class:`RawFrame`; :func:`read_linear_image` reads a linear
TIFF/EXR/PNG into a :class:`LinearFrame` (every pixel carries every channel);
:func:`frame_from_array` wraps NumPy arrays; :func:`load_frame` picks the
right one.  :func:`write_dng` writes an uncompressed CFA DNG that LibRaw reads
back bit-exactly (the synthetic frames of :mod:`phasecat.pipelines.synth`).

Both frame kinds answer the same questions, so the extraction code need not
care where a frame came from::

    frame.shape, frame.channels, frame.exposure_time_s
    frame.linear(channel)        # float32 (H, W), black level subtracted
    frame.channel_mask(channel)  # bool (H, W): which samples belong to it
    frame.saturated(margin)      # bool (H, W): at or near the white level

Pixel coordinates: ``x`` is the column, ``y`` the row, and pixel centres sit at
integer coordinates (pixel ``[i, j]`` covers x ∈ [j − ½, j + ½]).

The package: :mod:`.frames` (the frame kinds, channels, CFA patterns), :mod:`.readers` (RAW,
linear images, arrays), :mod:`.dng` (DNG writing), :mod:`.tags` (the TIFF/DNG tag codes both use; import them from there).

rawpy and OpenImageIO are imported inside the functions: nothing is
initialised at import time, so a forking worker (Celery prefork) initialises
them per process (rawpy#265).
"""

from __future__ import annotations

from .dng import MIN_RAW_SIZE, write_dng
from .frames import (
    CHANNEL_INDEX,
    CHANNELS,
    WHITE_LEVEL_14BIT,
    Frame,
    LinearFrame,
    RawFrame,
    cfa_channel_map,
    parse_cfa_pattern,
)
from .readers import LINEAR_IMAGE_EXTENSIONS, frame_from_array, load_frame, read_linear_image, read_raw

__all__ = [
    "CHANNELS",
    "CHANNEL_INDEX",
    "Frame",
    "LINEAR_IMAGE_EXTENSIONS",
    "LinearFrame",
    "MIN_RAW_SIZE",
    "RawFrame",
    "WHITE_LEVEL_14BIT",
    "cfa_channel_map",
    "frame_from_array",
    "load_frame",
    "parse_cfa_pattern",
    "read_linear_image",
    "read_raw",
    "write_dng",
]
