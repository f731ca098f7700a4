"""The camera's gain from the frames themselves, for a rig whose calibration states none.

The spot power's σ needs the shot noise of the summed spot samples.  With the gain (e⁻/DN) given, it
is modelled per sample; without it, the bins' own scatter would stand in, and inside the spot that
scatter is mostly the spot's edge and the beam's profile, not noise (σ of the level 5–10 % where the
error is a few tenths of a percent).  The halo just outside the spot has what a photon-transfer
estimate needs: many samples per annulus, a smooth signal far above the read noise.  A sample of
value x (DN/s, the merged bracket) that rests on Σt seconds of exposure holds x·Σt·g electrons, so its
shot-noise variance is x / (g·Σt); per annulus, after a quadratic in r is taken out (the halo's
slope and curvature across the annulus),

    g ≈ mean(x/Σt) / var(x − ramp),

and the median over the annuli is the estimate.  Anything else in the residual scatter (pixel response
non-uniformity, the lattice of the colour filter) makes the variance larger and the gain smaller, so
the σ that follows errs on the wide side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .frames import Mosaic

#: Samples an annulus needs to count.
MIN_SAMPLES = 40
#: Annuli the estimate needs.
MIN_ANNULI = 3
#: The ring the estimate reads starts this far outside the spot's edge (mm; past its blur) and is this wide.
GAIN_RING_GAP_MM = 0.5
GAIN_RING_MM = 3.0


@dataclass(frozen=True)
class GainEstimate:
    """Gain (e⁻/DN) from the halo's scatter, the annuli it rests on and their spread (relative, 1σ)."""

    e_per_dn: float
    annuli: int
    rel_spread: float


def estimate_gain(mosaic: Mosaic, *, center: tuple[float, float], pitch_mm: float, bin_mm: float,
                  r_lo_mm: float, r_hi_mm: float, channels: tuple[int, ...]) -> GainEstimate | None:
    """Photon-transfer gain from the annuli between ``r_lo_mm`` and ``r_hi_mm`` of ``center`` (px).

    Returns None when fewer than :data:`MIN_ANNULI` annuli have :data:`MIN_SAMPLES` usable samples.
    """
    if not (r_hi_mm > r_lo_mm > 0 and bin_mm > 0 and pitch_mm > 0):
        return None
    cx, cy = center[0] - mosaic.x0, center[1] - mosaic.y0
    h, w = mosaic.values.shape[-2:]
    half = r_hi_mm / pitch_mm + 1
    ya, yb = max(int(cy - half), 0), min(int(cy + half) + 2, h)
    xa, xb = max(int(cx - half), 0), min(int(cx + half) + 2, w)
    if ya >= yb or xa >= xb:
        return None
    yy, xx = np.mgrid[ya:yb, xa:xb]
    r = np.hypot(xx - cx, yy - cy) * pitch_mm
    ring = (r >= r_lo_mm) & (r < r_hi_mm)
    ts_all = np.asarray(mosaic.time_sum, float)
    ts = ts_all if ts_all.ndim == 0 else ts_all[ya:yb, xa:xb]
    ts = np.broadcast_to(np.maximum(ts, 1e-30), r.shape)
    gains: list[float] = []
    k = ((r - r_lo_mm) / bin_mm).astype(np.int64)
    for c in channels:
        if mosaic.channel_map is not None:
            vals = mosaic.values[ya:yb, xa:xb]
            use = ring & mosaic.valid[ya:yb, xa:xb] & (mosaic.channel_map[ya:yb, xa:xb] == c)
        else:
            p = mosaic.plane_channels.index(c)
            vals = mosaic.values[p, ya:yb, xa:xb]
            use = ring & mosaic.valid[p, ya:yb, xa:xb]
        for b in np.unique(k[use]):
            sel = use & (k == b)
            if int(sel.sum()) < MIN_SAMPLES:
                continue
            x = np.asarray(vals[sel], float)
            rr = r[sel]
            coef = np.polyfit(rr - rr.mean(), x, 2)
            resid = x - np.polyval(coef, rr - rr.mean())
            var = float(np.var(resid, ddof=3))
            shot = float(np.mean(np.maximum(x, 0.0) / ts[sel]))
            if var > 0 and shot > 0:
                gains.append(shot / var)
    if len(gains) < MIN_ANNULI:
        return None
    g = np.asarray(gains)
    med = float(np.median(g))
    spread = float(1.4826 * np.median(np.abs(g - med)) / med) if med > 0 else math.inf
    if not (med > 0 and math.isfinite(med)):
        return None
    return GainEstimate(e_per_dn=med, annuli=int(g.size), rel_spread=spread)


__all__ = ["GAIN_RING_GAP_MM", "GAIN_RING_MM", "MIN_ANNULI", "MIN_SAMPLES", "GainEstimate", "estimate_gain"]
