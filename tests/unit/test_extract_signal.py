"""The all-dark test refuses a frame only when nothing in it stands above the noise: the short member
of a bracket that records just the unscattered spot is kept (and serves the beam normalisation)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from phasecat.pipelines.extract import extract_frame_set
from phasecat.pipelines.extract.frames import MIN_SIGNAL_SAMPLES, check_signal
from phasecat.pipelines.rawio import read_raw, write_dng
from phasecat.schemas import ExtractionOptions
from phasecat.testing.captures import make_capture


def _noise_frame(rng: np.random.Generator, size: tuple[int, int] = (1200, 800)) -> np.ndarray:
    w, h = size
    return 512.0 + rng.normal(0.0, 2.0, (h, w))


def _dng(path: Path, img: np.ndarray, t: float) -> Path:
    cfa = np.clip(np.rint(img), 0, 16383).astype(np.uint16)
    return write_dng(path, cfa, black_level=512, white_level=16383, exposure_time_s=t)


def test_spot_only_frame_is_not_dark(tmp_path: Path) -> None:
    """An 88-sample unsaturated spot in a 1200×800 frame (under 0.01 % of the samples) is a signal."""
    rng = np.random.default_rng(7)
    img = _noise_frame(rng)
    yy, xx = np.mgrid[:800, :1200]
    disc = np.hypot(xx - 600.3, yy - 400.2) <= 5.3
    assert 80 <= disc.sum() <= 96, disc.sum()
    img[disc] += 3000.0
    fr = read_raw(_dng(tmp_path / "spot.dng", img, 1 / 5000))
    check_signal([fr], margin=0.0)  # must not raise


@pytest.mark.parametrize("hot", [0, MIN_SIGNAL_SAMPLES - 1])
def test_noise_and_hot_pixels_are_dark(hot: int, tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    img = _noise_frame(rng)
    ys, xs = rng.integers(0, 800, hot), rng.integers(0, 1200, hot)
    img[ys, xs] = 16000.0
    fr = read_raw(_dng(tmp_path / "dark.dng", img, 1 / 5000))
    with pytest.raises(ValueError, match=r"dark\.dng.*all dark"):
        check_signal([fr], margin=0.0)


def test_bracket_with_spot_only_member(tmp_path: Path) -> None:
    """A bracket whose 1/5000 s member shows only the spot: extracted, and that member records the
    spot unsaturated, so the beam normalisation is measured."""
    cap = make_capture(tmp_path, phase="hg:0.9", tau=0.2, size=(1200, 800), center=(600.3, 400.2),
                       exposures=(1 / 5000, 1 / 25), seed=9)
    short = read_raw(cap.frames[0])
    v = short.cfa.astype(float) - 512.0
    assert int(np.count_nonzero(v > 40)) < 400, "the short frame should hold the spot (and its edge) alone"
    assert v.max() < short.white_level - 512, "the spot must be unsaturated in the short frame"
    res = extract_frame_set(cap.frames, calibration=cap.calibration, coefficients=cap.coefficients,
                            options=ExtractionOptions(ms_correction="off", channels=["G"]))
    d = res.diagnostics[0]
    assert d.normalisation_beam is not None, "the spot-only member must give the beam normalisation"
