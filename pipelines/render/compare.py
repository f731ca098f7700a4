"""A measured phase function beside a Henyey–Greenstein of the same mean cosine, rendered the same way.

Two media that share σt, σs and g per channel transport light alike deep inside a dense liquid (the
similarity relation), so what differs between the two panels of :func:`render_hg_comparison` is what
the shape of p(θ) beyond its mean cosine does: the halo around the light box's squares seen through the
liquid, the sharpness of the forward peak, the glow at grazing angles.  Both panels are rendered with
the same scene, samples, seed and path depth, so the difference is not noise of one against the other.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from phasecat.pipelines.phase import CHANNELS, HenyeyGreenstein, coerce_phase

from .images import tonemap_srgb
from .preview import RenderOutput, render_preview

#: height of the label band above the panels, pixels (two lines)
LABEL_BAND = 36


@dataclass(frozen=True)
class Comparison:
    """The two renders and the labelled side-by-side PNG (measured left, Henyey–Greenstein right)."""

    measured: RenderOutput
    hg: RenderOutput
    g: dict[str, float]  #: per channel, the mean cosine both panels share
    png: bytes
    seconds: float


def hg_media(media: Mapping[Any, Any]) -> tuple[dict[str, tuple[Any, Any, Any]], dict[str, float]]:
    """``media`` with each channel's phase function replaced by a Henyey–Greenstein of its mean cosine."""
    out: dict[str, tuple[Any, Any, Any]] = {}
    g: dict[str, float] = {}
    for key, spec in media.items():
        name = str(getattr(key, "value", key))
        if not isinstance(spec, tuple | list) or len(spec) != 3:
            raise ValueError(f"media[{name!r}] must be (phase, sigma_t, sigma_s), got {spec!r:.80}")
        model = coerce_phase(spec[0], name, name=f"media[{name!r}]")
        g[name] = float(model.mean_cosine())
        out[name] = (HenyeyGreenstein(g[name]), spec[1], spec[2])
    return out, g


def _font(size: int) -> Any:
    """DejaVu Sans (shipped with Matplotlib: θ and – have glyphs), else Pillow's own font."""
    import importlib.util
    from pathlib import Path

    from PIL import ImageFont

    spec = importlib.util.find_spec("matplotlib")
    for folder in (spec.submodule_search_locations or []) if spec else []:
        path = Path(folder) / "mpl-data" / "fonts" / "ttf" / "DejaVuSans.ttf"
        if path.is_file():
            return ImageFont.truetype(str(path), size)
    return ImageFont.load_default(size=size)


def _label(image: NDArray[np.uint8], lines: list[tuple[int, str, str]]) -> NDArray[np.uint8]:
    """``image`` (8-bit RGB) with a dark band on top holding, at each x, a title and a second line."""
    from PIL import Image, ImageDraw

    h, w, _ = image.shape
    canvas = Image.new("RGB", (w, h + LABEL_BAND), (24, 24, 24))
    canvas.paste(Image.fromarray(image, mode="RGB"), (0, LABEL_BAND))
    draw = ImageDraw.Draw(canvas)
    big, small = _font(13), _font(11)
    for x, title, detail in lines:
        draw.text((x + 6, 3), title, fill=(240, 240, 240), font=big)
        draw.text((x + 6, 20), detail, fill=(190, 190, 190), font=small)
    return np.asarray(canvas, dtype=np.uint8)


def side_by_side(left: RenderOutput, right: RenderOutput, g: Mapping[str, float], *, exposure: float = 0.0) -> bytes:
    """The labelled PNG of two previews of one size: left the measured phase functions, right HG."""
    a, b = tonemap_srgb(left.preview, exposure=exposure), tonemap_srgb(right.preview, exposure=exposure)
    if a.shape != b.shape:
        raise ValueError(f"panels differ in size: {a.shape} and {b.shape}")
    gap = np.full((a.shape[0], 4, 3), 24, dtype=np.uint8)
    gs = "  ".join(f"{c} {g[c]:.3f}" for c in CHANNELS if c in g)
    labelled = _label(np.concatenate([a, gap, b], axis=1),
                      [(0, "measured p(θ)", f"g: {gs}"), (a.shape[1] + 4, "Henyey–Greenstein, same g", f"g: {gs}")])
    # already 8-bit sRGB: encode without another tone curve
    return _png_of_srgb(labelled, text={"Description": f"left: measured phase functions; right: Henyey-Greenstein "
                                                        f"of the same mean cosine per channel ({gs})"})


def _png_of_srgb(image: NDArray[np.uint8], *, text: Mapping[str, str]) -> bytes:
    from PIL import Image
    from PIL.PngImagePlugin import PngInfo

    info = PngInfo()
    for k, v in text.items():
        info.add_text(k, v)
    buf = io.BytesIO()
    Image.fromarray(image, mode="RGB").save(buf, format="PNG", pnginfo=info, compress_level=6)
    return buf.getvalue()


def render_hg_comparison(media: Mapping[Any, Any], *, exposure: float = 0.0, **options: Any) -> Comparison:
    """Render ``media`` twice — as measured and with Henyey–Greenstein phase functions of the same g per
    channel — with the same ``options`` (those of :func:`render_preview`), and put them side by side.

    ``max_depth="auto"`` is resolved once, on the measured media, so both panels share one path depth.
    """
    measured = render_preview(media, exposure=exposure, **options)
    hg, g = hg_media(media)
    hg_out = render_preview(hg, exposure=exposure, **{**options, "max_depth": measured.max_depth})
    png = side_by_side(measured, hg_out, g, exposure=exposure)
    return Comparison(measured=measured, hg=hg_out, g=g, png=png, seconds=measured.seconds + hg_out.seconds)


__all__ = ["Comparison", "hg_media", "render_hg_comparison", "side_by_side"]
