"""Linear radiance as 8-bit sRGB: tone mapping and deterministic PNG files."""

from __future__ import annotations

import io
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray


def tonemap_srgb(image: NDArray[Any], *, exposure: float = 0.0) -> NDArray[np.uint8]:
    """Linear radiance → 8-bit sRGB: multiply by 2^exposure, clip to [0, 1], sRGB transfer curve."""
    x = np.clip(np.asarray(image, dtype=np.float64) * 2.0 ** float(exposure), 0.0, 1.0)
    x = np.nan_to_num(x, nan=0.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    return np.asarray(np.round(s * 255.0), dtype=np.uint8)


def encode_png(image: NDArray[Any], *, exposure: float = 0.0, text: Mapping[str, str] | None = None) -> bytes:
    """PNG bytes of a linear HxWx3 image (sRGB tone-mapped), with optional text chunks; deterministic."""
    from PIL import Image
    from PIL.PngImagePlugin import PngInfo

    arr = tonemap_srgb(image, exposure=exposure)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"image must be HxWx3, got shape {arr.shape}")
    info = PngInfo()
    for k, v in (text or {}).items():
        info.add_text(str(k), str(v))
    buf = io.BytesIO()
    Image.fromarray(arr, mode="RGB").save(buf, format="PNG", pnginfo=info, optimize=False, compress_level=6)
    return buf.getvalue()
