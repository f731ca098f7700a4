"""The ideal screen irradiance each CFA sample records: the halo of its own channel plus the
unscattered spot, averaged over the pixel (:func:`render_screen`), or over the patch of screen a
pixel of a real camera sees, times its vignetting (:func:`render_screen_camera`).

The profile is steep near r = 0 (E1 ∝ 1/r for a pencil beam), so pixels near the centre are
supersampled: 32×32 close to the beam, 8×8 out to 32 px, the midpoint rule beyond (where its
error is < 1e-4 relative), and a 128×128 grid with a Richardson step in the 3×3 core.

Units: irradiance in power/mm², lengths in mm; pixel centres sit at integer coordinates
(x = column, y = row).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np

from ..rawio import CHANNELS, parse_cfa_pattern
from .profiles import ProfileLike, RadialProfile, _as_profile

BeamProfile = Literal["disc", "gaussian"]

# Supersampling tiers (see the module docstring): tier radii in px, sub-samples per pixel side.
_MID_TIER_PX = 32.0
_MID_SUPERSAMPLE = 8
_INNER_SUPERSAMPLE_MAX = 32
_CORE_PX = 1.5
_CORE_SUPERSAMPLE = 128
# Batch sizes that keep memory small: rows per block of the midpoint pass, sub-samples per batch.
_ROW_BLOCK = 256
_SUPERSAMPLE_CHUNK = 1 << 20


def _spot_irradiance(r_mm: np.ndarray, power: float, radius_mm: float, profile: BeamProfile) -> np.ndarray:
    """Unscattered spot E0(r): disc of radius a (P/πa²) or Gaussian with 1/e² radius w (2P/πw²·e^{−2r²/w²})."""
    if profile == "disc":
        return np.where(r_mm <= radius_mm, power / (np.pi * radius_mm**2), 0.0)
    return (2.0 * power / (np.pi * radius_mm**2)) * np.exp(-2.0 * (r_mm / radius_mm) ** 2)


def _spot_extent_mm(radius_mm: float, profile: BeamProfile) -> float:
    return radius_mm if profile == "disc" else 1.8 * radius_mm  # Gaussian: e^{−2·1.8²} ≈ 1.5e-3


def render_screen(
    profiles: Mapping[str, ProfileLike | RadialProfile],
    *,
    width: int,
    height: int,
    pixel_pitch_mm: float,
    center_px: tuple[float, float] | None = None,
    cfa_pattern: str = "RGGB",
    spot_power: Mapping[str, float] | None = None,
    beam_radius_mm: float = 0.0,
    beam_profile: BeamProfile = "disc",
) -> np.ndarray:
    """Ideal irradiance averaged over each CFA pixel, float64 (height, width), power/mm².

    Args:
        profiles: per channel ("R", "G", "B" — every channel of the pattern), the halo E(r):
            a callable r_mm → E, (r_edges, bin means), (r, samples) or a :class:`RadialProfile`.
        width, height: sensor size in samples.
        pixel_pitch_mm: size of one pixel on the screen, mm.
        center_px: beam centre (x, y) in pixels, sub-pixel, anywhere in the frame
            (default: the frame centre).
        cfa_pattern: 2×2 Bayer pattern, row-major.
        spot_power: per channel, the unscattered power reaching the screen (P0·e^{−σt L}); none if None.
        beam_radius_mm: spot radius (disc radius, or Gaussian 1/e² radius); 0 puts the whole spot
            power into the pixel containing the centre.
        beam_profile: "disc" or "gaussian".
    """
    width, height = int(width), int(height)
    if width < 2 or height < 2:
        raise ValueError(f"frame size must be at least 2x2, got {width}x{height}")
    if not (math.isfinite(pixel_pitch_mm) and pixel_pitch_mm > 0):
        raise ValueError(f"pixel_pitch_mm must be positive, got {pixel_pitch_mm!r}")
    if not (math.isfinite(beam_radius_mm) and beam_radius_mm >= 0):
        raise ValueError(f"beam_radius_mm must be ≥ 0, got {beam_radius_mm!r}")
    if beam_profile not in ("disc", "gaussian"):
        raise ValueError(f"beam_profile must be 'disc' or 'gaussian', got {beam_profile!r}")
    cx, cy = ((width - 1) / 2.0, (height - 1) / 2.0) if center_px is None else map(float, center_px)
    if not (-0.5 <= cx <= width - 0.5 and -0.5 <= cy <= height - 0.5):
        raise ValueError(f"center_px = ({cx}, {cy}) lies outside the {width}x{height} frame")
    pattern = parse_cfa_pattern(cfa_pattern)
    needed = sorted({CHANNELS[int(i)] for i in pattern.ravel()})
    missing = [c for c in needed if c not in profiles]
    if missing:
        raise ValueError(f"profiles missing for channel(s) {missing} of CFA pattern {cfa_pattern!r}")
    h = float(pixel_pitch_mm)
    corners = [(0, 0), (width - 1, 0), (0, height - 1), (width - 1, height - 1)]
    r_max = max(math.hypot(x - cx, y - cy) for x, y in corners) * h + 2 * h
    tab = {
        c: _as_profile(profiles[c], r_min=1e-3 * h, r_max=r_max, name=f"profile[{c!r}]") for c in needed
    }
    spots = {c: float((spot_power or {}).get(c, 0.0)) for c in needed}
    for c, p in spots.items():
        if not (math.isfinite(p) and p >= 0):
            raise ValueError(f"spot_power[{c!r}] must be ≥ 0, got {p!r}")
    has_spot = any(p > 0 for p in spots.values())
    spot_extent = _spot_extent_mm(beam_radius_mm, beam_profile) if has_spot and beam_radius_mm > 0 else 0.0

    out = np.empty((height, width), dtype=np.float64)
    # Midpoint rule everywhere first, per CFA sub-lattice and in row blocks (memory stays small).
    for dy in range(2):
        for dx in range(2):
            ch = CHANNELS[int(pattern[dy, dx])]
            cols = np.arange(dx, width, 2)
            xs2 = ((cols - cx) * h) ** 2
            for r0 in range(dy, height, 2 * _ROW_BLOCK):
                rows = np.arange(r0, min(height, r0 + 2 * _ROW_BLOCK), 2)
                rr = np.sqrt(((rows - cy) * h)[:, None] ** 2 + xs2[None, :])
                val = tab[ch](rr, 0.5 * h)
                if spot_extent > 0 and spots[ch] > 0:
                    val = val + _spot_irradiance(rr, spots[ch], beam_radius_mm, beam_profile)
                out[rows[0] : rows[-1] + 1 : 2, dx::2] = val

    # Supersample the steep centre: the 3×3 core (with a Richardson step), an inner tier covering
    # the spot, and a mid tier out to 32 px.
    inner_px = max(4.0, spot_extent / h + 3.0)
    inner_ss = int(np.clip(256.0 / inner_px, 8, _INNER_SUPERSAMPLE_MAX))
    mid_px = max(_MID_TIER_PX, 2.0 * inner_px)
    tiers = ((mid_px, _MID_SUPERSAMPLE, inner_px), (inner_px, inner_ss, _CORE_PX), (_CORE_PX, _CORE_SUPERSAMPLE, -1.0))
    for radius_px, ss, r_inner in tiers:
        x0, x1 = max(0, int(math.floor(cx - radius_px))), min(width - 1, int(math.ceil(cx + radius_px)))
        y0, y1 = max(0, int(math.floor(cy - radius_px))), min(height - 1, int(math.ceil(cy + radius_px)))
        jj, ii = np.meshgrid(np.arange(x0, x1 + 1), np.arange(y0, y1 + 1))
        d = np.hypot(jj - cx, ii - cy)
        sel = (d <= radius_px) & (d > r_inner)
        if not sel.any():
            continue
        pj, pi = jj[sel], ii[sel]
        args = (pj, pi, tab, spots, pattern, (cx, cy), h, beam_radius_mm, beam_profile)
        vals = _supersampled_mean(*args, ss=ss)
        if ss == _CORE_SUPERSAMPLE:
            # Next to a 1/r singularity the midpoint error is first order in the sub-cell size.
            vals = 2.0 * vals - _supersampled_mean(*args, ss=ss // 2)
        out[pi, pj] = vals

    if has_spot and beam_radius_mm == 0:
        # A pencil beam: the whole unscattered power lands in the pixel containing the centre.
        j, i = min(width - 1, max(0, int(round(cx)))), min(height - 1, max(0, int(round(cy))))
        out[i, j] += spots[CHANNELS[int(pattern[i % 2, j % 2])]] / (h * h)
    return out


def _subsample_means(r: np.ndarray, chan: np.ndarray, tab: Mapping[str, Any], cell: float,
                     spots: Mapping[str, float], beam_radius_mm: float, beam_profile: BeamProfile) -> np.ndarray:
    """Per sample (rows of ``r``, sub-sample radii in mm), the mean irradiance of its channel's halo plus
    the unscattered spot."""
    out = np.empty(r.shape[0])
    for k in np.unique(chan):
        c = CHANNELS[int(k)]
        m = chan == k
        e = tab[c](r[m], cell)
        if spots[c] > 0 and beam_radius_mm > 0:
            e = e + _spot_irradiance(r[m], spots[c], beam_radius_mm, beam_profile)
        out[m] = e.mean(axis=1)
    return out


def _supersampled_mean(
    pj: np.ndarray,
    pi: np.ndarray,
    tab: Mapping[str, RadialProfile],
    spots: Mapping[str, float],
    pattern: np.ndarray,
    center: tuple[float, float],
    h: float,
    beam_radius_mm: float,
    beam_profile: BeamProfile,
    *,
    ss: int,
) -> np.ndarray:
    """Mean irradiance over pixels (pi, pj) from an ss×ss midpoint grid, in batches."""
    cx, cy = center
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    cell = 0.5 * h / ss
    vals = np.empty(pj.size)
    step = max(1, _SUPERSAMPLE_CHUNK // (ss * ss))
    for start in range(0, pj.size, step):
        bj, bi = pj[start : start + step], pi[start : start + step]
        sx = (bj[:, None, None] + offs[None, None, :] - cx) * h
        sy = (bi[:, None, None] + offs[None, :, None] - cy) * h
        rr = np.sqrt(sx**2 + sy**2).reshape(bj.size, ss * ss)
        chan = pattern[bi % 2, bj % 2]
        vals[start : start + step] = _subsample_means(rr, chan, tab, cell, spots, beam_radius_mm, beam_profile)
    return vals


# ---------------------------------------------------------------------------
# Through a camera: lens distortion, tilt, vignetting
# ---------------------------------------------------------------------------


def _camera_grid(camera: Any, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Screen positions (mm) and vignetting of the pixel centres of ``rows``, full width."""
    u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), rows.astype(np.float64))
    X, Y = camera.pixels_to_screen(u, v)
    return u, v, np.stack([X, Y], axis=-1), camera.vignetting_factor(u, v)


def render_screen_camera(
    profiles: Mapping[str, ProfileLike | RadialProfile],
    *,
    camera: Any,
    beam_center_mm: tuple[float, float] = (0.0, 0.0),
    cfa_pattern: str = "RGGB",
    spot_power: Mapping[str, float] | None = None,
    beam_radius_mm: float = 0.0,
    beam_profile: BeamProfile = "disc",
) -> np.ndarray:
    """What each CFA sample of ``camera`` records of the screen, float64 (height, width): the mean
    screen radiance over the patch the pixel sees (the halo E(r) with r measured on the screen from
    ``beam_center_mm``, plus the spot), times the camera's vignetting.

    The patch of a pixel is the image of its square under the camera's mapping, linearised at the
    pixel centre (a pixel is far smaller than the distortion's scale); pixels near the beam are
    supersampled in those tiers of :func:`render_screen`.
    """
    pattern = parse_cfa_pattern(cfa_pattern)
    needed = sorted({CHANNELS[int(i)] for i in pattern.ravel()})
    missing = [c for c in needed if c not in profiles]
    if missing:
        raise ValueError(f"profiles missing for channel(s) {missing} of CFA pattern {cfa_pattern!r}")
    width, height = int(camera.width), int(camera.height)
    bx, by = (float(v) for v in beam_center_mm)
    rows = np.arange(height)
    u, v, XY, vig = _camera_grid(camera, rows)
    rr = np.hypot(XY[..., 0] - bx, XY[..., 1] - by)
    J = camera.jacobian(u, v)
    pitch = np.sqrt(np.abs(np.linalg.det(J)))
    r_max = float(rr.max()) + 4 * float(pitch.max())
    hmin = float(pitch.min())
    tab = {c: _as_profile(profiles[c], r_min=1e-3 * hmin, r_max=r_max, name=f"profile[{c!r}]") for c in needed}
    spots = {c: float((spot_power or {}).get(c, 0.0)) for c in needed}
    chan = pattern[(v.astype(int)) % 2, (u.astype(int)) % 2]
    out = np.empty((height, width))
    for k in np.unique(chan):
        c = CHANNELS[int(k)]
        m = chan == k
        e = tab[c](rr[m], 0.5 * float(np.median(pitch)))
        if spots[c] > 0 and beam_radius_mm > 0:
            e = e + _spot_irradiance(rr[m], spots[c], beam_radius_mm, beam_profile)
        out[m] = e
    # supersampling tiers by distance from the beam in pixels
    r_px = rr / pitch
    spot_extent = _spot_extent_mm(beam_radius_mm, beam_profile) if beam_radius_mm > 0 and any(spots.values()) else 0.0
    inner_px = max(4.0, spot_extent / hmin + 3.0)
    inner_ss = int(np.clip(256.0 / inner_px, 8, _INNER_SUPERSAMPLE_MAX))
    mid_px = max(_MID_TIER_PX, 2.0 * inner_px)
    for radius_px, ss, r_inner in ((mid_px, _MID_SUPERSAMPLE, inner_px), (inner_px, inner_ss, _CORE_PX),
                                   (_CORE_PX, _CORE_SUPERSAMPLE, -1.0)):
        sel = (r_px <= radius_px) & (r_px > r_inner)
        if not sel.any():
            continue
        ii, jj = np.nonzero(sel)

        def mean_of(ss: int, ii: np.ndarray = ii, jj: np.ndarray = jj) -> np.ndarray:
            offs = (np.arange(ss) + 0.5) / ss - 0.5
            gu, gv = np.meshgrid(offs, offs)
            du, dv = gu.ravel(), gv.ravel()
            vals = np.empty(ii.size)
            step = max(1, _SUPERSAMPLE_CHUNK // (ss * ss))
            for s0 in range(0, ii.size, step):
                bi, bj = ii[s0 : s0 + step], jj[s0 : s0 + step]
                Jb = J[bi, bj]
                sx = XY[bi, bj, 0][:, None] + Jb[:, 0, 0, None] * du + Jb[:, 0, 1, None] * dv - bx
                sy = XY[bi, bj, 1][:, None] + Jb[:, 1, 0, None] * du + Jb[:, 1, 1, None] * dv - by
                r = np.hypot(sx, sy)
                cell = 0.5 * float(np.median(pitch[bi, bj])) / ss
                ch = chan[bi, bj]
                vals[s0 : s0 + step] = _subsample_means(r, ch, tab, cell, spots, beam_radius_mm, beam_profile)
            return vals

        vals = mean_of(ss)
        if ss == _CORE_SUPERSAMPLE:
            vals = 2.0 * vals - mean_of(ss // 2)
        out[ii, jj] = vals
    return out * vig
