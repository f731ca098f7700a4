"""Radial profiles per channel straight from the CFA samples, with ``np.bincount``.

One pass over the crop computes every sample's annulus; the channel and
bin index form a single key so that three bincounts (count, Σv, Σv²) give
mean, sample variance and count of every (channel, bin).  The sample
variance is corrected for the radial slope of the profile inside the bin
(the spread of a linear ramp over a bin of width Δr is slope²·Δr²/12), so
that steep inner bins do not claim noise they do not have.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .frames import Mosaic


@dataclass
class RadialProfile:
    """Per-bin statistics of one channel.  Radii in mm, values in DN/s per sample."""

    edges_mm: np.ndarray
    count: np.ndarray
    mean: np.ndarray
    stderr: np.ndarray
    saturated: np.ndarray  # saturated samples per bin
    r_mean_mm: np.ndarray

    @property
    def centers_mm(self) -> np.ndarray:
        return 0.5 * (self.edges_mm[1:] + self.edges_mm[:-1])

    @property
    def area_mm2(self) -> np.ndarray:
        return math.pi * (self.edges_mm[1:] ** 2 - self.edges_mm[:-1] ** 2)


def radial_profiles(
    mosaic: Mosaic,
    *,
    center_xy: tuple[float, float],
    pixel_pitch_mm: float,
    bin_mm: float,
    r_max_mm: float,
    channels: tuple[int, ...],
) -> dict[int, RadialProfile]:
    """Bin the mosaic's samples by distance from ``center_xy`` (full-frame pixel coordinates).

    Returns one :class:`RadialProfile` per channel index in ``channels`` (0 = R, 1 = G, 2 = B).
    """
    if not (bin_mm > 0 and r_max_mm > bin_mm):
        raise ValueError(f"need 0 < bin_mm < r_max_mm, got bin_mm={bin_mm!r}, r_max_mm={r_max_mm!r}")
    h, w = mosaic.shape
    nb = int(math.ceil(r_max_mm / bin_mm))
    scale = np.float32(pixel_pitch_mm / bin_mm)
    dx = ((np.arange(w, dtype=np.float32) + np.float32(mosaic.x0 - center_xy[0])) * scale) ** 2
    dy = ((np.arange(h, dtype=np.float32) + np.float32(mosaic.y0 - center_xy[1])) * scale) ** 2
    rb = np.sqrt(dy[:, None] + dx[None, :])  # radius in bin units, float32 (h, w)
    idx = rb.astype(np.int32)
    np.minimum(idx, nb, out=idx)  # nb = overflow bin (outside r_max)
    nkeys = 3 * (nb + 1)
    dump = nkeys  # masked samples
    out: dict[int, RadialProfile] = {}
    if mosaic.channel_map is not None:
        key = idx + mosaic.channel_map.astype(np.int32) * (nb + 1)
        good = np.where(mosaic.valid, key, dump)
        sat_key = np.where(mosaic.saturated, key, dump)
        vals = mosaic.values
        stats = _bincount_stats(good.ravel(), vals.ravel(), rb.ravel(), nkeys + 1)
        nsat = np.bincount(sat_key.ravel(), minlength=nkeys + 1)
        for c in channels:
            sl = slice(c * (nb + 1), c * (nb + 1) + nb)
            out[c] = _profile(stats, nsat, sl, nb, bin_mm)
        return out
    for p, c in enumerate(mosaic.plane_channels):
        if c not in channels:
            continue
        good = np.where(mosaic.valid[p], idx, nb + 1)
        sat_key = np.where(mosaic.saturated[p], idx, nb + 1)
        stats = _bincount_stats(good.ravel(), mosaic.values[p].ravel(), rb.ravel(), nb + 2)
        nsat = np.bincount(sat_key.ravel(), minlength=nb + 2)
        out[c] = _profile(stats, nsat, slice(0, nb), nb, bin_mm)
    return out


def _bincount_stats(key: np.ndarray, v: np.ndarray, rb: np.ndarray, n: int) -> tuple[np.ndarray, ...]:
    cnt = np.bincount(key, minlength=n).astype(np.float64)
    s1 = np.bincount(key, weights=v, minlength=n)
    s2 = np.bincount(key, weights=v * v, minlength=n)
    sr = np.bincount(key, weights=rb, minlength=n)
    return cnt, s1, s2, sr


def _profile(
    stats: tuple[np.ndarray, ...], nsat: np.ndarray, sl: slice, nb: int, bin_mm: float
) -> RadialProfile:
    cnt, s1, s2, sr = (s[sl] for s in stats)
    with np.errstate(divide="ignore", invalid="ignore"):
        mean = np.where(cnt > 0, s1 / np.maximum(cnt, 1), 0.0)
        var = np.where(cnt > 1, (s2 - cnt * mean * mean) / np.maximum(cnt - 1, 1), 0.0)
        r_mean = np.where(cnt > 0, sr / np.maximum(cnt, 1) * bin_mm, (np.arange(nb) + 0.5) * bin_mm)
    # remove the spread of the radial ramp inside each bin (slope from neighbouring means)
    slope = np.gradient(mean)  # per bin
    var = np.maximum(var - slope * slope / 12.0, 0.25 * np.maximum(var, 0.0))
    stderr = np.sqrt(np.maximum(var, 0.0) / np.maximum(cnt, 1))
    edges = np.arange(nb + 1, dtype=np.float64) * bin_mm
    return RadialProfile(edges, cnt, mean, stderr, nsat[sl].astype(np.float64), r_mean)
