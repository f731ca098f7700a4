"""The measured-vs-Henyey–Greenstein side-by-side: both panels share g, σt, σs, seed and depth, so an HG
medium gives two equal panels and a two-lobe one with strong back-scattering two different ones."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from phasecat.pipelines.phase import HenyeyGreenstein, TwoLobeHG
from phasecat.pipelines.render import hg_media, render_hg_comparison
from phasecat.pipelines.render.compare import LABEL_BAND

OPTIONS = {"scene": "sphere", "width": 24, "height": 24, "samples": 8, "seed": 1, "denoise": False}


def test_hg_media_keep_g_and_coefficients() -> None:
    two = TwoLobeHG(0.9, 0.8, -0.5)
    out, g = hg_media({"R": (two, 0.2, 0.1), "G": ("hg:0.5", 0.3, 0.2), "B": (HenyeyGreenstein(0.1), 0.4, 0.3)})
    assert g["R"] == pytest.approx(two.mean_cosine()) and g["G"] == pytest.approx(0.5)
    assert isinstance(out["R"][0], HenyeyGreenstein) and out["R"][1:] == (0.2, 0.1)
    assert out["R"][0].mean_cosine() == pytest.approx(g["R"])


def _panels(png: bytes) -> tuple[np.ndarray, np.ndarray]:
    img = np.asarray(Image.open(io.BytesIO(png)), dtype=np.float64)[LABEL_BAND:]
    w = (img.shape[1] - 4) // 2
    return img[:, :w], img[:, w + 4:]


def test_an_hg_medium_gives_equal_panels_and_a_two_lobe_one_does_not() -> None:
    same = render_hg_comparison({c: (HenyeyGreenstein(0.7), 0.3, 0.28) for c in "RGB"}, **OPTIONS)
    left, right = _panels(same.png)
    assert left.shape == (24, 24, 3) and np.abs(left - right).max() <= 1.0, "same phase: same image"
    # g = 0.42 either way, but a backward lobe: more light comes back towards the camera
    two = TwoLobeHG(0.8, 0.6, -0.3)
    differ = render_hg_comparison({c: (two, 0.3, 0.28) for c in "RGB"}, **OPTIONS)
    assert differ.measured.max_depth == differ.hg.max_depth
    left, right = _panels(differ.png)
    assert np.abs(left - right).mean() > 1.0, "the shape beyond g shows"
