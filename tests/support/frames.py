"""Small frames the command-line tests share."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phasecat.pipelines.rawio import write_dng


def flagged_frame(directory: Path) -> Path:
    """A 80 × 60 DNG of read noise and a 4 × 4 px spot: its extraction takes about a second and carries
    error-severity flags (too few angles, no usable halo)."""
    img = 512 + np.random.default_rng(0).normal(0, 2, (60, 80))
    img[28:32, 38:42] += 5000
    return write_dng(directory / "f.dng", np.clip(np.rint(img), 0, 16383).astype(np.uint16), black_level=512,
                     white_level=16383, exposure_time_s=0.01)
