"""Denoising with Intel Open Image Denoise (PyPI's ``pyoidn``, on the CPU).

The denoiser cleans the averaged image, guided by the first surface's albedo and normal from Mitsuba's
``aov`` integrator.  A preview keeps the noisy image (``image``, ``png_noisy``) next to the denoised one
(``denoised``, ``png``): the noise figures describe the noisy image; the denoiser trades its variance
for some blur (bench/bench_render.py).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

#: Mitsuba ``aov`` channels the denoiser is given: surface albedo and shading normal of the first hit
_AOVS = "albedo:albedo,nn:sh_normal"
#: samples per pixel of the albedo/normal render (antialiased guides; OIDN prefilters what noise is left)
AOV_SAMPLES = 16


def denoiser_available() -> bool:
    """Whether Intel Open Image Denoise (PyPI's ``pyoidn``) can be imported."""
    import importlib.util

    return importlib.util.find_spec("pyoidn") is not None


def guide_buffers(aov: NDArray[Any]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Albedo and normal guides for the denoiser from Mitsuba's ``aov`` output (HxWx6: albedo, normal).

    A delta surface (the glass, the liquid's surface), an emitter and the background have no diffuse
    albedo: there the albedo guide is 1 and the normal guide 0 — the colour seen there is light through or
    from it, with no surface texture to keep, as Open Image Denoise asks for such pixels (measured on the
    sphere scene: a little closer to the converged image than the glass's own normals).  Normals are
    world-space, in [−1, 1].
    """
    a = np.asarray(aov, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] < 6:
        raise ValueError(f"aov image must be HxWx6 (albedo, normal), got shape {a.shape}")
    albedo = np.clip(np.nan_to_num(a[..., 0:3]), 0.0, 1.0)
    blank = albedo.max(axis=2) <= 1e-6
    albedo[blank] = 1.0
    normal = np.clip(np.nan_to_num(a[..., 3:6]), -1.0, 1.0)
    normal[blank] = 0.0
    return albedo.astype(np.float32), normal.astype(np.float32)


def denoise_image(
    image: NDArray[Any], *, albedo: NDArray[Any] | None = None, normal: NDArray[Any] | None = None
) -> NDArray[np.float32]:
    """Denoise a linear HDR HxWx3 image with Open Image Denoise's ``RT`` filter (high quality).

    ``albedo`` (in [0, 1]) and ``normal`` (in [−1, 1]) guide it; a normal needs an albedo.  Values are
    radiance (the light box's bright squares are 1) and stay so: the filter runs in HDR mode.  The result
    is finite and ≥ 0.
    """
    import pyoidn

    color = np.ascontiguousarray(np.asarray(image, dtype=np.float32))
    if color.ndim != 3 or color.shape[2] != 3:
        raise ValueError(f"image must be HxWx3, got shape {color.shape}")
    if not np.all(np.isfinite(color)) or color.min() < 0:
        raise ValueError("image must be finite and ≥ 0 to be denoised")
    if normal is not None and albedo is None:
        raise ValueError("a normal guide needs an albedo guide (Open Image Denoise's rule)")
    guides = {}
    for name, g in (("albedo", albedo), ("normal", normal)):
        if g is not None:
            arr = np.ascontiguousarray(np.asarray(g, dtype=np.float32))
            if arr.shape != color.shape:
                raise ValueError(f"{name} guide has shape {arr.shape}, the image {color.shape}")
            guides[name] = arr
    out = pyoidn.denoise(color, guides.get("albedo"), guides.get("normal"), hdr=True, quality="high")
    out = np.nan_to_num(np.asarray(out, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    return np.maximum(out, 0.0)
