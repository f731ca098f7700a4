"""The unscattered spot as the frames show it: its edge and its radius (docs/physics.md §2, §4).

The rig calibration's ``beam_radius_mm`` is easy to leave unset (0, a pencil beam) while the beam
that reaches the screen is a disc of a few tenths of a millimetre.  Trusting that 0 cuts the spot
power at a fraction of the disc (the beam normalisation then comes out several times too large),
lets spot-edge samples into the halo bins and drops the beam convolution from the kernel.  When a
bracket records the spot unsaturated, the frames measure it:

* the **edge**: the outer end of the steep drop of the radial profile that starts at the centre
  (d ln Ē / d ln r < :data:`STEEP_SLOPE`; the halo falls like 1/r or 1/r²);
* the **radius**: from the second moment of the spot power, a = √(2⟨r²⟩), exact for a top-hat disc
  of radius a (and the 1/e² radius of a Gaussian beam), with the halo under the spot (a power law
  fitted to the bins just outside the edge) and the pixel size (+h²/6) taken out.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .binning import RadialProfile
from .frames import Mosaic

#: Log-log slope of the radial profile steeper than which the drop is the spot's edge, not the halo.
STEEP_SLOPE = -3.0
#: Relative 1σ of a channel's spot level from fewer than three samples (shot noise of a bright spot
#: sample is < 1 %; the floor also covers a pixel grazing the spot's edge).
LEVEL_REL_FLOOR = 0.02
#: Fewest samples inside the edge for a usable second moment.
MIN_SPOT_SAMPLES = 12


@dataclass(frozen=True)
class SpotMeasurement:
    """The spot in the frames: ``edge_mm`` (where the steep drop ends, mm), ``radius_mm`` (top-hat
    radius with the same second moment, mm; None when saturated or too few samples)."""

    edge_mm: float
    radius_mm: float | None
    samples: int



def _window_samples(
    mosaic: Mosaic, channel: int, win: np.ndarray, ya: int, yb: int, xa: int, xb: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(values, saturated, usable) of one channel inside the window ``win`` of rows ya:yb, columns
    xa:xb — for a CFA mosaic (one plane, a channel map) or a multi-plane linear image."""
    if mosaic.channel_map is not None:
        vals = mosaic.values[ya:yb, xa:xb]
        sel = win & (mosaic.channel_map[ya:yb, xa:xb] == channel)
        return vals, mosaic.saturated[ya:yb, xa:xb] & sel, sel & mosaic.valid[ya:yb, xa:xb]
    p = mosaic.plane_channels.index(channel)
    vals = mosaic.values[p, ya:yb, xa:xb]
    return vals, mosaic.saturated[p, ya:yb, xa:xb] & win, win & mosaic.valid[p, ya:yb, xa:xb]

def spot_edge_mm(prof: RadialProfile, *, max_mm: float) -> float:
    """Outer edge (mm) of the contiguous steep drop that starts within the first bins; 0 if none.

    Steep: the log-log slope between a bin and the next one is below :data:`STEEP_SLOPE`; the edge is
    the outer end of the last bin of the run that is still brighter than that drop allows.
    """
    m = np.asarray(prof.mean, float)
    r = np.asarray(prof.r_mean_mm, float)
    hi = prof.edges_mm[1:]
    n = min(int(np.searchsorted(hi, max_mm + 1e-9)), m.size - 1)
    if n < 2:
        return 0.0
    ok = (m[:n] > 0) & (m[1 : n + 1] > 0) & (prof.count[:n] > 0) & (prof.count[1 : n + 1] > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = np.where(ok, np.log(m[1 : n + 1] / np.where(ok, m[:n], 1.0)) / np.log(r[1 : n + 1] / r[:n]), 0.0)
    steep = ok & (slope < STEEP_SLOPE)
    if not steep[: min(4, n)].any():
        return 0.0
    k = int(np.argmax(steep))
    while k + 1 < n and steep[k + 1]:
        k += 1
    return float(hi[k])


def measure_spot(
    mosaic: Mosaic,
    profiles: dict[int, RadialProfile],
    *,
    center_xy: tuple[float, float],
    pixel_pitch_mm: float,
    max_mm: float,
) -> SpotMeasurement:
    """Edge and second-moment radius of the unscattered spot, from the merged mosaic.

    Every channel gives its own ⟨r²⟩ (the spot has one shape, each channel its own scale); they are
    combined weighted by their spot sample counts.  A channel with a saturated sample inside the edge
    gives none.
    """
    pitch = float(pixel_pitch_mm)
    edge = max((spot_edge_mm(p, max_mm=max_mm) for p in profiles.values()), default=0.0)
    if edge <= 0:
        return SpotMeasurement(0.0, None, 0)
    # the moment window: past the edge by two pixels (the edge bin is coarse); then once more out to
    # 1.8 radii, where a Gaussian beam's tail is down to 1.5e-3 of its peak
    first = _second_moment_radius(mosaic, profiles, center_xy, pitch, edge + 2.0 * pitch)
    if first is None:
        return SpotMeasurement(edge, None, 0)
    second = _second_moment_radius(mosaic, profiles, center_xy, pitch, max(edge, 1.8 * first[0]) + 2.0 * pitch)
    a, n_tot = second if second is not None else first
    return SpotMeasurement(max(edge, a), a, n_tot)


def _halo_power_law(prof: RadialProfile, r_w: float) -> Callable[[np.ndarray], np.ndarray]:
    """The halo under the spot: a power law A·r^s fitted (log-log) to the bins just outside r_w."""
    lo, hi = prof.edges_mm[:-1], prof.edges_mm[1:]
    out = (lo >= r_w) & (hi <= 2.0 * r_w + 4.0 * (hi[0] - lo[0])) & (prof.count > 0) & (prof.mean > 0)
    if int(out.sum()) < 2:
        return lambda x: np.zeros_like(x)
    s, ln_a = np.polyfit(np.log(prof.r_mean_mm[out]), np.log(prof.mean[out]), 1)
    s = float(np.clip(s, -3.0, 0.0))  # no steeper than the far halo, never rising outwards
    a = math.exp(float(ln_a))
    return lambda x: a * np.power(x, s)


def _disc_box(
    mosaic: Mosaic, center_xy: tuple[float, float], pitch: float, radius_mm: float
) -> tuple[tuple[int, int, int, int], np.ndarray] | None:
    """The mosaic rows ``ya:yb`` and columns ``xa:xb`` that hold a disc of ``radius_mm`` about
    ``center_xy`` (pixels, full-frame), with two pixels of margin, and each sample's distance from
    the centre in mm; None when the box misses the mosaic."""
    rp = radius_mm / pitch + 2
    cx0, cy0 = center_xy[0] - mosaic.x0, center_xy[1] - mosaic.y0
    ya, yb = max(0, int(cy0 - rp)), min(mosaic.shape[0], int(cy0 + rp) + 1)
    xa, xb = max(0, int(cx0 - rp)), min(mosaic.shape[1], int(cx0 + rp) + 1)
    if ya >= yb or xa >= xb:
        return None
    yy, xx = np.mgrid[ya:yb, xa:xb]
    return (ya, yb, xa, xb), np.hypot(xx - cx0, yy - cy0) * pitch


def _second_moment_radius(
    mosaic: Mosaic, profiles: dict[int, RadialProfile], center_xy: tuple[float, float], pitch: float, r_w: float
) -> tuple[float, int] | None:
    """√(2⟨r²⟩) of the spot power inside r_w (halo removed, pixel size corrected) and the samples."""
    box = _disc_box(mosaic, center_xy, pitch, r_w)
    if box is None:
        return None
    (ya, yb, xa, xb), r = box
    win = r <= r_w
    num = den = 0.0
    n_tot = 0
    for c, prof in profiles.items():
        vals, sat, use = _window_samples(mosaic, c, win, ya, yb, xa, xb)
        if sat.any() or int(use.sum()) < MIN_SPOT_SAMPLES:
            continue
        rs = r[use]
        v = vals[use].astype(np.float64) - _halo_power_law(prof, r_w)(np.maximum(rs, 0.5 * pitch))
        s0 = float(np.sum(v))
        if not s0 > 0:
            continue
        m2 = float(np.sum(v * rs * rs)) / s0 + pitch * pitch / 6.0
        n = int(use.sum())
        num += n * m2
        den += n
        n_tot += n
    if den <= 0:
        return None
    m2 = num / den
    return math.sqrt(max(2.0 * m2, 0.0)), n_tot


def channel_levels(
    mosaic: Mosaic, channels: tuple[int, ...], *, center_xy: tuple[float, float], pixel_pitch_mm: float,
    inner_mm: float,
) -> dict[int, tuple[float, float, int]]:
    """Per channel, the mean spot level (DN/s per sample), its standard error and the sample count,
    over the samples whose whole pixel lies within ``inner_mm`` of the centre.

    The ratios of these levels give every channel's share of the spot shape, which all channels have
    in common: the spot power of a sparse channel (R and B are one sample in four) then rests on the
    shape sampled by every sample, not on which of its few lattice points the spot's edge happens to
    cover (a 0.5 mm disc on a 0.4 mm R lattice: ±10 %).
    """
    pitch = float(pixel_pitch_mm)
    r_in = inner_mm - 0.71 * pitch  # pixel centre to its farthest corner
    out: dict[int, tuple[float, float, int]] = {}
    if r_in <= 0:
        return out
    box = _disc_box(mosaic, center_xy, pitch, r_in)
    if box is None:
        return out
    (ya, yb, xa, xb), r = box
    win = r <= r_in
    for c in channels:
        vals, sat, use = _window_samples(mosaic, c, win, ya, yb, xa, xb)
        n = int(use.sum())
        if sat.any() or n < 1:
            continue
        v = vals[use].astype(np.float64)
        level = float(v.mean())
        # scatter of the samples; with fewer than three, a floor of LEVEL_REL_FLOOR of the level
        se = float(v.std(ddof=1)) / math.sqrt(n) if n >= 3 else LEVEL_REL_FLOOR * abs(level)
        out[c] = (level, se, n)
    return out


def correct_lattice_sampling(
    profiles: dict[int, RadialProfile],
    mosaic: Mosaic,
    *,
    center_xy: tuple[float, float],
    pixel_pitch_mm: float,
    from_mm: float,
    n_bins: int = 40,
) -> None:
    """Rescale the inner bins' means to annulus averages (in place).

    A bin mean averages the channel's samples, which sit on that channel's lattice (every other
    pixel for R and B); the kernel averages the annulus.  Next to the spot, where the halo is steep
    and a bin holds a few dozen samples, the two differ by a few per cent, with opposite signs for R
    and B (0.4 mm lattice, 0.4 mm bins at r = 1.2 mm: +2 %, −2 %).  With the bin's local power law
    Ē ∝ r^s (s from the neighbouring means), the factor is annulus-mean(r^s) / sample-mean(r_s^s).
    Bins starting inside ``from_mm`` (the spot) and beyond ``n_bins`` are left alone.
    """
    pitch = float(pixel_pitch_mm)
    any_prof = next(iter(profiles.values()), None)
    if any_prof is None:
        return
    edges = any_prof.edges_mm
    bin_mm = float(edges[1] - edges[0])
    nb = min(int(n_bins), edges.size - 1)
    r_out = float(edges[nb])
    rp = r_out / pitch + 2
    cx0, cy0 = center_xy[0] - mosaic.x0, center_xy[1] - mosaic.y0
    ya, yb = max(0, int(cy0 - rp)), min(mosaic.shape[0], int(cy0 + rp) + 1)
    xa, xb = max(0, int(cx0 - rp)), min(mosaic.shape[1], int(cx0 + rp) + 1)
    if ya >= yb or xa >= xb:
        return
    yy, xx = np.mgrid[ya:yb, xa:xb]
    r = np.hypot(xx - cx0, yy - cy0) * pitch
    k = (r / bin_mm).astype(np.int64)
    lo, hi = edges[:nb], edges[1 : nb + 1]
    for c, prof in profiles.items():
        if mosaic.channel_map is not None:
            use = mosaic.valid[ya:yb, xa:xb] & (mosaic.channel_map[ya:yb, xa:xb] == c) & (k < nb)
        else:
            use = mosaic.valid[mosaic.plane_channels.index(c), ya:yb, xa:xb] & (k < nb)
        m = prof.mean[:nb]
        rm = prof.r_mean_mm[:nb]
        # bins past the spot and past every saturated sample (a partly masked bin keeps only its outer
        # samples, and its neighbour's slope is the spot's edge, not the halo's)
        sat = np.nonzero(prof.saturated[:nb] > 0)[0]
        start = max(from_mm, float(hi[sat[-1]]) if sat.size else 0.0)
        good = (m > 0) & (prof.count[:nb] > 0) & (lo >= start - 1e-9)
        if good.sum() < 3:
            continue
        # local log-log slope from the good bins only (one-sided at the first one)
        gi = np.nonzero(good)[0]
        s = np.full(nb, -1.0)
        s[gi] = np.gradient(np.log(m[gi]), np.log(rm[gi]))
        s = np.clip(s, -4.0, 0.0)
        kk, rs = k[use], r[use]
        s_k = s[kk]
        cnt = np.bincount(kk, minlength=nb)[:nb]
        powered = np.bincount(kk, weights=np.power(np.maximum(rs, 1e-9), s_k), minlength=nb)[:nb]
        sample_mean = powered / np.maximum(cnt, 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            near2 = np.abs(s + 2.0) < 1e-6
            sp2 = np.where(near2, 1.0, s + 2.0)
            annulus = np.where(
                near2,
                2.0 * np.log(hi / np.maximum(lo, 1e-300)) / (hi**2 - lo**2),
                2.0 * (hi**sp2 - lo**sp2) / (sp2 * (hi**2 - lo**2)),
            )
            f = annulus / sample_mean
        ok = good & (cnt > 0) & np.isfinite(f) & (f > 0.5) & (f < 2.0)
        f = np.where(ok, f, 1.0)
        prof.mean[:nb] = np.where(ok, m * f, m)
        prof.stderr[:nb] = np.where(ok, prof.stderr[:nb] * f, prof.stderr[:nb])
