"""Synthetic camera frames of the screen: ideal irradiance → Bayer sensor → DNG.

The scene (docs/physics.md §2): a beam crosses the liquid along +z and hits the
diffusing screen at the beam centre; the camera under the screen sees the
radial halo E(r) of the scattered light (one profile per colour channel) plus
the unscattered spot, power P0·e^{−σt L}, spread over a disc or a Gaussian of
the beam radius.  This module turns that into what a real camera records:

1. :func:`render_screen` — the ideal irradiance averaged over every CFA pixel
   (each sample sees its own channel's profile).  The profile is steep near
   r = 0 (E1 ∝ 1/r for a pencil beam), so pixels near the centre are
   supersampled (32×32 close to the beam, 8×8 out to 32 px, midpoint beyond,
   where the midpoint error is < 1e-4 relative).
2. :func:`expose` — gain (DN per unit irradiance·s), exposure time, Poisson shot
   noise on photo-electrons, Gaussian read noise, dark current, black level,
   rounding and clipping at the white level (14 bit: 16383).
3. :func:`expose_bracket` / :func:`dark_frame` — an exposure bracket of the same
   scene with independent noise, and dark frames.
4. :func:`synthesize_campaign_frame` — the whole thing from a phase function
   and the medium's coefficients, with a truth dictionary (phase tables per
   channel, coefficients, geometry, calibration, sensor and noise parameters);
   :func:`write_frame_set` writes the DNGs and the JSON sidecar.

Units: irradiance in beam-power units per mm² (the forward model's E1 with
``power`` = P0), lengths in mm, exposure in s, sensor values in DN.  Pixel
centres sit at integer coordinates (x = column, y = row).  A fixed seed gives
identical frames; every frame draws from its own stream
(``SeedSequence(seed, spawn_key=(role, index))``), so adding exposures to a
bracket leaves the earlier frames unchanged.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ._hashing import file_sha256
from .rawio import (
    CHANNELS,
    WHITE_LEVEL_14BIT,
    cfa_channel_map,
    parse_cfa_pattern,
    write_dng,
)

__all__ = [
    "ProfileLike",
    "RadialProfile",
    "SensorModel",
    "SynthFrameSet",
    "WrittenFrameSet",
    "dark_frame",
    "expose",
    "expose_bracket",
    "render_screen",
    "synthesize_campaign_frame",
    "write_dng",
    "write_frame_set",
]

#: A radial irradiance profile: a callable r_mm → E(r), or (r_edges, bin means) / (r, samples) arrays.
ProfileLike = Callable[[np.ndarray], np.ndarray] | tuple[np.ndarray, np.ndarray]

BeamProfile = Literal["disc", "gaussian"]

# Supersampling tiers (see module docstring).
_MID_TIER_PX = 32.0
_MID_SUPERSAMPLE = 8
_INNER_SUPERSAMPLE_MAX = 32
_ROW_BLOCK = 256
_SUPERSAMPLE_CHUNK = 1 << 20  # sub-samples per batch
_CORE_PX = 1.5
# θ samples of the truth tables in the sidecar (the phase module's grid refined near the peak).
_TRUTH_GRID_N = 2049
_CORE_SUPERSAMPLE = 128
# Geometric radial grid for tabulating callables (evaluation nodes; a log-log spline between them)
# and the dense grid the spline is resampled on for fast linear interpolation of r·E(r).
_GRID_RATIO = 1.05
_DENSE_RATIO = 1.002
# Mean signal above which a sample saturates for certain (multiples of the white level).
_SATURATION_CAP = 4.0


# ---------------------------------------------------------------------------
# Radial profiles
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class RadialProfile:
    """A radial irradiance profile tabulated for fast evaluation.

    Stores r·E(r) on a grid (smooth even where E ∝ 1/r) and the enclosed power
    Φ(r) = 2π ∫₀ʳ r' E(r') dr', so that a sample point closer to the centre than
    its own cell radius ``a`` gets the cell's mean Φ(a)/(π a²) instead of a
    singular point value.
    """

    r: np.ndarray  # mm, increasing, r[0] = 0
    q: np.ndarray  # r·E(r), power/mm
    enclosed: np.ndarray  # Φ(r), power

    @classmethod
    def from_callable(
        cls,
        func: Callable[[np.ndarray], np.ndarray],
        *,
        r_min: float,
        r_max: float,
        ratio: float = _GRID_RATIO,
        breakpoints: Sequence[float] = (),
        finite_at_zero: bool = False,
        name: str = "profile",
    ) -> RadialProfile:
        """Tabulate ``func`` (r_mm → E) on a geometric grid from ``r_min`` to ``r_max`` (node ratio
        ``ratio``, refined around each radius in ``breakpoints`` where the profile has a kink, e.g. the
        beam radius), through a cubic spline in (ln r, ln E) — exact for power laws, so an expensive
        profile needs only ~200 evaluations for ~3e-5 relative accuracy.  Below ``r_min`` the profile
        continues as E = const (``finite_at_zero``: a finite beam) or as r·E = const (a pencil beam's 1/r).
        """
        if not (0 < r_min < r_max) or not math.isfinite(r_max):
            raise ValueError(f"{name}: need 0 < r_min < r_max, got {r_min!r}, {r_max!r}")
        if not ratio > 1:
            raise ValueError(f"{name}: ratio must be > 1, got {ratio!r}")
        n = int(math.ceil(math.log(r_max / r_min) / math.log(ratio))) + 1
        nodes = [np.geomspace(r_min, r_max, max(n, 2))]
        for b in breakpoints:
            if r_min < b < r_max:
                d = np.geomspace(1e-4, 0.3, 12)
                nodes.append(np.concatenate([b * (1 - d), [b], b * (1 + d)]))
        r = np.unique(np.clip(np.concatenate(nodes), r_min, r_max))
        e = np.asarray(func(r), dtype=np.float64)
        if e.shape != r.shape:
            raise ValueError(f"{name}: callable returned shape {e.shape} for {r.shape} radii")
        _check_profile_values(e, name)
        dense = np.geomspace(r_min, r_max, int(math.ceil(math.log(r_max / r_min) / math.log(_DENSE_RATIO))) + 1)
        dense = np.union1d(dense, r)
        if np.all(e > 0) and r.size >= 4:
            from scipy.interpolate import CubicSpline

            e_dense = np.exp(CubicSpline(np.log(r), np.log(e))(np.log(dense)))
        else:  # zeros: no logarithm; r·E linear is still exact for 1/r
            e_dense = np.interp(dense, r, r * e) / dense
        q0 = 0.0 if finite_at_zero else r_min * e[0]
        return cls._build(np.concatenate([[0.0], dense]), np.concatenate([[q0], dense * e_dense]))

    @classmethod
    def from_arrays(cls, r_in: np.ndarray, values: np.ndarray, *, name: str = "profile") -> RadialProfile:
        """(r_edges, bin means) with len(r) = len(values) + 1, or point samples with equal lengths.
        E is interpolated linearly between bin centres, constant inside the first bin, zero beyond."""
        r_arr = np.asarray(r_in, dtype=np.float64).ravel()
        v = np.asarray(values, dtype=np.float64).ravel()
        _check_profile_values(v, name)
        if not np.all(np.isfinite(r_arr)) or r_arr.size < 2 or np.any(np.diff(r_arr) <= 0) or r_arr[0] < 0:
            raise ValueError(f"{name}: radii must be finite, ≥ 0 and strictly increasing (mm)")
        if r_arr.size == v.size + 1:
            centres = 0.5 * (r_arr[1:] + r_arr[:-1])
            r_end = r_arr[-1]
        elif r_arr.size == v.size:
            centres, r_end = r_arr, r_arr[-1]
        else:
            raise ValueError(
                f"{name}: {r_arr.size} radii for {v.size} values; give edges (n + 1) or samples (n)"
            )
        r_nodes = np.concatenate([[0.0], centres, [r_end, r_end * (1 + 1e-12)]])
        e_nodes = np.concatenate([[v[0]], v, [v[-1], 0.0]])
        if centres[0] == 0.0:
            r_nodes, e_nodes = r_nodes[1:], e_nodes[1:]
        # Dense enough that r·E between nodes is represented by linear interpolation of E.
        r_fine = np.union1d(r_nodes, np.linspace(0.0, r_end, 4097))
        e_fine = np.interp(r_fine, r_nodes, e_nodes)
        return cls._build(r_fine, r_fine * e_fine)

    @classmethod
    def _build(cls, r: np.ndarray, q: np.ndarray) -> RadialProfile:
        enclosed = np.concatenate([[0.0], np.cumsum(np.pi * (q[1:] + q[:-1]) * np.diff(r))])
        return cls(r=r, q=q, enclosed=enclosed)

    def __call__(self, r_mm: np.ndarray, cell_radius_mm: float = 0.0) -> np.ndarray:
        """E(r) (r beyond the table → 0); inside ``cell_radius_mm`` the mean over that disc."""
        r_mm = np.asarray(r_mm)
        q = np.interp(r_mm, self.r, self.q, right=0.0)
        a = max(float(cell_radius_mm), float(self.r[1]) * 0.5)
        with np.errstate(divide="ignore", invalid="ignore"):
            e = q / r_mm
        inner = r_mm < a
        if np.any(inner):
            e = np.where(inner, self.power_within(a) / (np.pi * a * a), e)
        return e

    def power_within(self, r_mm: float) -> float:
        """Φ(r): power on the screen inside radius r (mm), exact for the piecewise-linear r·E."""
        r = float(r_mm)
        if r >= self.r[-1]:
            return float(self.enclosed[-1])
        k = max(0, int(np.searchsorted(self.r, r, side="right")) - 1)
        q_r = float(np.interp(r, self.r, self.q))
        return float(self.enclosed[k] + np.pi * (self.q[k] + q_r) * (r - self.r[k]))


def _check_profile_values(e: np.ndarray, name: str) -> None:
    bad = ~np.isfinite(e)
    if bad.any():
        raise ValueError(f"{name}: irradiance profile has {int(bad.sum())} non-finite value(s)")
    if (e < 0).any():
        raise ValueError(f"{name}: irradiance profile is negative (min {float(e.min())!r})")


def _as_profile(p: ProfileLike | RadialProfile, *, r_min: float, r_max: float, name: str) -> RadialProfile:
    if isinstance(p, RadialProfile):
        return p
    if isinstance(p, tuple) and len(p) == 2:
        return RadialProfile.from_arrays(p[0], p[1], name=name)
    if callable(p):
        return RadialProfile.from_callable(p, r_min=r_min, r_max=r_max, name=name)
    raise ValueError(f"{name}: profile must be a callable r_mm → E or (r, values) arrays, got {type(p).__name__}")


# ---------------------------------------------------------------------------
# Ideal screen irradiance per CFA sample
# ---------------------------------------------------------------------------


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
# Sensor
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class SensorModel:
    """A linear Bayer sensor.

    Attributes:
        gain: DN per unit irradiance·s (irradiance in power/mm²), the unknown gain of docs/physics.md §2.
        e_per_dn: conversion gain, photo-electrons per DN (sets the shot noise: var = DN/e_per_dn).
        read_noise_dn: Gaussian read noise, DN rms.
        black_level: DN, whole numbers, scalar or per channel.
        white_level: clipping level, DN (14 bit: 16383).
        dark_current_dn_per_s: mean dark signal rate, DN/s (with its own shot noise).
    """

    gain: float = 1.0
    e_per_dn: float = 3.0
    read_noise_dn: float = 2.0
    black_level: float | Mapping[str, float] = 512
    white_level: int = WHITE_LEVEL_14BIT
    dark_current_dn_per_s: float = 0.0
    cfa_pattern: str = "RGGB"
    camera_model: str = "Phasecat Synthetic 14-bit"

    def __post_init__(self) -> None:
        for name in ("gain", "e_per_dn"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v!r}")
        for name in ("read_noise_dn", "dark_current_dn_per_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be ≥ 0, got {v!r}")
        parse_cfa_pattern(self.cfa_pattern)
        blacks = self.black_levels()
        if not (0 < int(self.white_level) <= 65535) or self.white_level <= max(blacks.values()):
            raise ValueError(f"white_level must be in (black_level, 65535] DN, got {self.white_level!r}")

    def black_levels(self) -> dict[str, float]:
        if isinstance(self.black_level, Mapping):
            out = {c: float(self.black_level[c]) for c in CHANNELS if c in self.black_level}
            if set(out) != set(CHANNELS):
                raise ValueError(f"black_level needs R, G and B, got {sorted(self.black_level)}")
        else:
            out = {c: float(self.black_level) for c in CHANNELS}
        for c, v in out.items():
            if not (math.isfinite(v) and v >= 0 and v == round(v)):
                raise ValueError(f"black_level[{c!r}] must be a whole number of DN ≥ 0, got {v!r}")
        return out

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["black_level"] = self.black_levels()
        return d


def _frame_rng(seed: int | None, role: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(role, index)))


def expose(
    irradiance: np.ndarray,
    *,
    sensor: SensorModel,
    exposure_time_s: float,
    rng: np.random.Generator | int | None = 0,
) -> np.ndarray:
    """One exposure of an ideal irradiance map → uint16 CFA mosaic in DN.

    mean signal S = gain·E·t + dark·t (DN above black); photo-electrons ~ Poisson(S·e_per_dn);
    DN = round(black + electrons/e_per_dn + N(0, read²)), clipped to [0, white_level].
    So a flat field has mean S and variance S/e_per_dn + read² (before rounding: + 1/12).
    """
    e = np.asarray(irradiance, dtype=np.float64)
    if e.ndim != 2:
        raise ValueError(f"irradiance must be 2-D (height, width), got shape {e.shape}")
    if not np.isfinite(e).all() or (e < 0).any():
        raise ValueError("irradiance must be finite and ≥ 0 everywhere")
    if not (math.isfinite(exposure_time_s) and exposure_time_s > 0):
        raise ValueError(f"exposure_time_s must be positive, got {exposure_time_s!r}")
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    signal = e * (sensor.gain * exposure_time_s)
    signal += sensor.dark_current_dn_per_s * exposure_time_s
    # Anything whose mean is far above full scale saturates for certain: cap it (Poisson of huge λ is waste).
    np.minimum(signal, _SATURATION_CAP * sensor.white_level, out=signal)
    electrons = gen.poisson(signal * sensor.e_per_dn).astype(np.float32)
    dn = electrons * np.float32(1.0 / sensor.e_per_dn)
    if sensor.read_noise_dn > 0:
        dn += gen.standard_normal(dn.shape, dtype=np.float32) * np.float32(sensor.read_noise_dn)
    blacks = sensor.black_levels()
    lut = np.array([blacks[c] for c in CHANNELS], dtype=np.float32)
    dn += lut[cfa_channel_map(sensor.cfa_pattern, *dn.shape)]
    np.rint(dn, out=dn)
    np.clip(dn, 0, sensor.white_level, out=dn)
    return dn.astype(np.uint16)


def expose_bracket(
    irradiance: np.ndarray,
    *,
    sensor: SensorModel,
    exposure_times_s: Sequence[float],
    seed: int | None = 0,
) -> list[np.ndarray]:
    """The same scene at several exposure times, independent noise per frame (stream (0, i))."""
    if len(exposure_times_s) == 0:
        raise ValueError("exposure_times_s is empty")
    return [
        expose(irradiance, sensor=sensor, exposure_time_s=float(t), rng=_frame_rng(seed, 0, i))
        for i, t in enumerate(exposure_times_s)
    ]


def dark_frame(
    sensor: SensorModel,
    *,
    width: int,
    height: int,
    exposure_time_s: float,
    seed: int | None = 0,
    index: int = 0,
) -> np.ndarray:
    """A dark frame: black level + dark current·t (with shot noise) + read noise (stream (1, index))."""
    zero = np.zeros((int(height), int(width)))
    return expose(zero, sensor=sensor, exposure_time_s=exposure_time_s, rng=_frame_rng(seed, 1, index))


# ---------------------------------------------------------------------------
# A whole synthetic capture from a phase function
# ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SynthFrameSet:
    """Frames of one synthetic capture and the truth behind them.

    Attributes:
        frames: uint16 CFA mosaics, one per exposure time.
        exposure_times_s: seconds, as ``frames``.
        darks: dark frames (one per exposure time) or empty.
        irradiance: float64 ideal pixel-averaged irradiance (power/mm²) per sample.
        sensor: the sensor that exposed them.
        truth: JSON-serialisable dictionary (see :func:`synthesize_campaign_frame`).
    """

    frames: list[np.ndarray]
    exposure_times_s: list[float]
    darks: list[np.ndarray]
    irradiance: np.ndarray
    sensor: SensorModel
    truth: dict[str, Any] = field(default_factory=dict)


def _per_channel(value: float | Sequence[float] | Mapping[str, float], name: str,
                 channels: Sequence[str]) -> dict[str, float]:
    if isinstance(value, Mapping):
        missing = [c for c in channels if c not in value]
        if missing:
            raise ValueError(f"{name} has no value for channel(s) {missing}")
        out = {c: float(value[c]) for c in channels}
    elif isinstance(value, (int, float)):
        out = {c: float(value) for c in channels}
    else:
        vals = [float(v) for v in value]
        if len(vals) == 1:
            vals = vals * len(channels)
        if len(vals) != len(channels):
            raise ValueError(f"{name} needs 1 or {len(channels)} values (R,G,B), got {len(vals)}")
        out = dict(zip(channels, vals, strict=True))
    for c, v in out.items():
        if not math.isfinite(v):
            raise ValueError(f"{name}[{c!r}] must be finite, got {v!r}")
    return out


def _phase_models(phase: Any, channels: Sequence[str]) -> dict[str, Any]:
    """One phase model per channel.  A text spec is parsed per channel, so ``mie:`` without ``wl``
    gets each channel's wavelength (:data:`phasecat.pipelines.phase.CHANNEL_WAVELENGTHS_NM`) and a
    ``table:`` file with one table per channel gives each its own."""
    from . import phase as phase_mod

    if isinstance(phase, Mapping):
        missing = [c for c in channels if c not in phase]
        if missing:
            raise ValueError(f"phase has no model for channel(s) {missing}")
        raw = {c: phase[c] for c in channels}
    else:
        raw = {c: phase for c in channels}
    return {c: phase_mod.parse_phase_spec(p, channel=c) if isinstance(p, str) else p for c, p in raw.items()}


def _truth_table(model: Any, channel: str, spec_text: str) -> dict[str, Any]:
    """The truth as a PhaseFunctionTable (JSON dict) on a grid refined near the forward peak."""
    from phasecat import schemas

    from . import phase as phase_mod

    g = float(model.mean_cosine())
    theta = np.asarray(phase_mod.grid_for(model, _TRUTH_GRID_N), dtype=np.float64)
    values = np.asarray(model.pdf(theta), dtype=np.float64)
    table = schemas.PhaseFunctionTable(
        channel=schemas.Channel(channel),
        theta=theta.tolist(),
        values=values.tolist(),
        measured=[True] * theta.size,
        g=g,
        provenance=schemas.Provenance(source="synthetic-truth", method=spec_text,
                                      parameters={"spec": spec_text}),
    )
    return table.model_dump(mode="json")


def _model_spec(model: Any) -> str:
    try:
        return str(model.spec())
    except Exception:  # noqa: BLE001 - a model without a round-trip spec is still usable
        return str(getattr(model, "name", type(model).__name__))


def _add_multiple_scattering(
    tabs: dict[str, RadialProfile],
    *,
    models: Mapping[str, Any],
    sigma_t: Mapping[str, float],
    sigma_s: Mapping[str, float],
    depth_mm: float,
    power: float,
    beam_radius_mm: float,
    beam_profile: BeamProfile,
    r_min: float,
    r_max: float,
    pitch_mm: float,
    engine: Literal["mc", "auto"],
    photons: int,
    seed: int,
    screen_weights: tuple[float, ...] | None = None,
) -> tuple[dict[str, RadialProfile], str]:
    """E1 (exact, already in ``tabs``) + E_ms traced by the photon engine, per channel.

    Only orders ≥ 2 come from Monte Carlo: the exact E1 keeps the steep centre noise-free, and E_ms is
    broad, so a running mean over neighbouring annuli removes the tracer's noise without bias.
    Channels with identical media are traced once (the engine shares them).
    """
    from .photon import Beam, Medium, SlabScene, choose_engine, simulate
    from .photon.tally import smooth_radial

    beam = (
        Beam("pencil", 0.0) if beam_radius_mm <= 0
        else Beam("tophat" if beam_profile == "disc" else "gaussian", beam_radius_mm)
    )
    # Tally well past the frame's corner: the running mean is one-sided in the last bins, and a falling
    # E_ms would be biased high there.
    r_tally = 1.5 * r_max
    bins = int(min(6000, max(50, math.ceil(r_tally / max(pitch_mm, 0.05)))))
    scene = SlabScene(
        depth_mm=depth_mm,
        media=tuple(Medium(channel=c, sigma_t=sigma_t[c], sigma_s=sigma_s[c], phase=models[c]) for c in tabs),
        beam=beam, r_max_mm=r_tally, bins=bins, screen_response=screen_weights,
    )
    chosen, reason = choose_engine(scene, engine)
    if chosen != "mc":
        return tabs, f"single_scattering ({reason})"
    out = simulate(scene, photons=photons, seed=seed, engine="mc")
    new: dict[str, RadialProfile] = {}
    for ch in out.channels:
        e_ms, _ = smooth_radial(ch.radial[2], ch.radial_stderr[2])
        centres = 0.5 * (ch.r_edges_mm[1:] + ch.r_edges_mm[:-1])
        single = tabs[ch.channel]

        def halo(r: np.ndarray, single: RadialProfile = single, centres: np.ndarray = centres,
                 e_ms: np.ndarray = power * e_ms) -> np.ndarray:
            r = np.asarray(r, dtype=np.float64)
            return np.asarray(single(r, 0.0)) + np.interp(r, centres, e_ms)

        new[ch.channel] = RadialProfile.from_callable(
            halo, r_min=r_min, r_max=r_max, breakpoints=[beam_radius_mm] if beam_radius_mm > 0 else [],
            finite_at_zero=beam_radius_mm > 0, name=f"E1+E_ms[{ch.channel!r}]",
        )
    return new, f"single_scattering+monte_carlo_ms ({out.photons} photons, seed {seed}; {reason})"


def _screen_response(spec: Any) -> tuple[Callable[[np.ndarray], np.ndarray] | None, str]:
    if spec is None:
        return None, "none"
    if callable(spec):
        return spec, str(getattr(spec, "__name__", "callable"))
    from .calibration.response import parse_screen_response

    fn, text = parse_screen_response(str(spec))
    return (None, text) if text == "none" else (fn, text)


def _screen_weight_table(fn: Callable[[np.ndarray], np.ndarray]) -> tuple[float, ...]:
    from .calibration.response import screen_weight_table

    return screen_weight_table(fn)


def synthesize_campaign_frame(
    *,
    phase: Any,
    depth_mm: float,
    sigma_t: float | Sequence[float] | Mapping[str, float],
    sigma_s: float | Sequence[float] | Mapping[str, float],
    pixel_pitch_mm: float = 0.1,
    size: tuple[int, int] = (1200, 800),
    center_px: tuple[float, float] | None = None,
    exposures_s: Sequence[float] = (1 / 25,),
    seed: int | None = 0,
    beam_radius_mm: float = 0.5,
    beam_profile: BeamProfile = "disc",
    power: float = 1.0,
    gain: float | None = None,
    e_per_dn: float = 3.0,
    read_noise_dn: float = 2.0,
    black_level: float | Mapping[str, float] = 512,
    white_level: int = WHITE_LEVEL_14BIT,
    dark: bool = False,
    dark_current_dn_per_s: float = 0.0,
    cfa_pattern: str = "RGGB",
    profiles: Mapping[str, ProfileLike | RadialProfile] | None = None,
    profile_source: str | None = None,
    orders: Literal["single", "all", "auto"] = "single",
    ms_photons: int = 4_000_000,
    ms_seed: int = 99,
    camera_model: str = "Phasecat Synthetic 14-bit",
    rig_id: str = "synthetic",
    medium_slug: str = "synthetic",
    camera: Any | None = None,
    screen_response: Any | None = None,
    beam_center_mm: tuple[float, float] | None = None,
) -> SynthFrameSet:
    """Simulate one capture (an exposure bracket, optional dark frames) with its truth.

    Args:
        phase: a spec ("hg:0.9", "2hg:w,g1,g2", "mie:…", "table:FILE"), a phase model, or a mapping
            channel → spec/model.  A single Mie spec is evaluated per channel at 600/540/460 nm.
        depth_mm: liquid depth L, mm.
        sigma_t, sigma_s: mm⁻¹, one value or one per channel (R, G, B).
        pixel_pitch_mm: pixel size on the screen, mm.
        size: (width, height) in samples.
        center_px: beam centre (x, y), pixels; default the frame centre.
        exposures_s: exposure times, s.
        seed: fixed seed → identical frames.
        beam_radius_mm, beam_profile: the beam (disc radius or Gaussian 1/e² radius).
        power: beam power P0 (arbitrary unit; irradiance is in that unit per mm²).
        gain: DN per unit irradiance·s; None chooses it like a photographer: the halo just outside
            the spot (r = beam radius + 3 px) reaches half of full scale at the longest exposure, so
            the spot saturates there while short exposures of a bracket can record it.  Pass an
            explicit gain to compare frames of one rig (e.g. a clear-water reference).
        profiles: per channel radial halo profile (e.g. all scattering orders from the photon
            tracer) replacing the single-scattering E1(r).
        orders: without ``profiles``, which scattering orders the halo holds: ``"single"`` (the exact
            E1 only), ``"all"`` (E1 plus multiple scattering E_ms traced by the photon engine with
            ``ms_photons`` photons and ``ms_seed``), ``"auto"`` (all orders unless the tracer's
            engine choice finds multiple scattering below 1 % of single scattering).
        dark: also simulate one dark frame per exposure.
        camera: a :class:`phasecat.pipelines.calibration.PinholeCamera` seeing the screen (lens
            distortion, tilt, vignetting); replaces ``pixel_pitch_mm``, ``size`` and ``center_px``.
            The beam meets the screen at ``beam_center_mm`` (default: where the camera's axis does).
        screen_response: the diffuser's T(θ) — a callable θ → T or a spec (``1-0.3sin2``,
            ``cos:0.5``, ``table:FILE``): every scattering order reaching the screen at incidence θ is
            weighted by T(θ); the unscattered spot arrives at normal incidence (T = 1).

    Returns:
        :class:`SynthFrameSet`; ``truth`` holds: ``channels``, ``phase`` (PhaseFunctionTable JSON per
        channel), ``phase_spec``, ``coefficients`` / ``medium`` (Medium JSON), ``calibration``
        (RigCalibration JSON), ``geometry`` (size, pitch, depth, ``beam_center_px``), ``beam``
        (power, radius, profile, unscattered power per channel), ``sensor``, ``exposures_s``,
        ``seed``, ``profile`` (r_mm and E per channel, for checks).
    """
    from phasecat import schemas

    from . import forward

    channels = list(CHANNELS)
    width, height = (int(v) for v in size)
    if not (math.isfinite(depth_mm) and depth_mm > 0):
        raise ValueError(f"depth_mm must be positive, got {depth_mm!r}")
    if not (math.isfinite(power) and power > 0):
        raise ValueError(f"power must be positive, got {power!r}")
    st = _per_channel(sigma_t, "sigma_t", channels)
    ss = _per_channel(sigma_s, "sigma_s", channels)
    for c in channels:
        if st[c] < 0 or ss[c] < 0:
            raise ValueError(f"sigma_t and sigma_s must be ≥ 0 mm⁻¹, got {st[c]!r}, {ss[c]!r} for {c}")
        if ss[c] > st[c] * (1 + 1e-12):
            raise ValueError(f"sigma_s[{c!r}] = {ss[c]!r} exceeds sigma_t = {st[c]!r} mm⁻¹ (albedo > 1)")
    times = [float(t) for t in exposures_s]
    if not times:
        raise ValueError("exposures_s is empty")
    for t in times:
        if not (math.isfinite(t) and t > 0):
            raise ValueError(f"exposure times must be positive, got {t!r} s")
    models = _phase_models(phase, channels)
    specs = {c: _model_spec(m) for c, m in models.items()}
    response_fn, response_spec = _screen_response(screen_response)

    h = float(pixel_pitch_mm)
    if camera is not None:
        width, height, h = int(camera.width), int(camera.height), float(camera.pitch_mm)
        bmm = camera.screen_center_mm if beam_center_mm is None else beam_center_mm
        beam_mm = (float(bmm[0]), float(bmm[1]))
        pu, pv = camera.screen_to_pixels(np.array(beam_mm[0]), np.array(beam_mm[1]))
        cx, cy = float(pu), float(pv)
        if not (-0.5 <= cx <= width - 0.5 and -0.5 <= cy <= height - 0.5):
            raise ValueError(f"beam_center_mm = {beam_mm} is outside the camera's view")
        bu = np.concatenate([np.arange(width), np.arange(width), np.zeros(height), np.full(height, width - 1)])
        bv = np.concatenate([np.zeros(width), np.full(width, height - 1), np.arange(height), np.arange(height)])
        BX, BY = camera.pixels_to_screen(bu.astype(float), bv.astype(float))
        r_max = float(np.max(np.hypot(BX - beam_mm[0], BY - beam_mm[1]))) + 4 * h * 1.2
    else:
        cx, cy = ((width - 1) / 2.0, (height - 1) / 2.0) if center_px is None else (float(center_px[0]),
                                                                                    float(center_px[1]))
        r_max = max(math.hypot(x - cx, y - cy) for x, y in ((0, 0), (width, 0), (0, height), (width, height)))
        r_max = (r_max + 2) * h

    # The halo: given profiles, or E1(r) of the forward model (computed once per distinct channel).
    tabs: dict[str, RadialProfile] = {}
    if profiles is not None:
        for c in channels:
            if c not in profiles:
                raise ValueError(f"profiles has no entry for channel {c!r}")
            tabs[c] = _as_profile(profiles[c], r_min=1e-3 * h, r_max=r_max, name=f"profiles[{c!r}]")
        source = profile_source or "given"
    else:
        cache: dict[tuple[str, float, float], RadialProfile] = {}
        for c in channels:
            # Channels with the same model and coefficients share one E1 evaluation.
            key = (specs[c] if hasattr(models[c], "spec") else f"id:{id(models[c])}", st[c], ss[c])
            if key not in cache:
                model, sig_t, sig_s = models[c], st[c], ss[c]

                def e1(r: np.ndarray, model: Any = model, sig_t: float = sig_t, sig_s: float = sig_s) -> np.ndarray:
                    return np.asarray(
                        forward.single_scattering_irradiance(
                            r, phase=model, depth_mm=depth_mm, sigma_t=sig_t, sigma_s=sig_s,
                            power=power, beam_radius_mm=beam_radius_mm, screen_response=response_fn,
                        ),
                        dtype=np.float64,
                    )

                cache[key] = RadialProfile.from_callable(
                    e1, r_min=beam_radius_mm / 50 if beam_radius_mm > 0 else 1e-3 * h, r_max=r_max,
                    breakpoints=[beam_radius_mm] if beam_radius_mm > 0 else [],
                    finite_at_zero=beam_radius_mm > 0, name=f"E1[{c!r}]",
                )
            tabs[c] = cache[key]
        source = "single_scattering"
        if orders not in ("single", "all", "auto"):
            raise ValueError(f"orders = {orders!r} must be 'single', 'all' or 'auto'")
        if orders != "single":
            tabs, source = _add_multiple_scattering(
                tabs, models=models, sigma_t=st, sigma_s=ss, depth_mm=depth_mm, power=power,
                beam_radius_mm=beam_radius_mm, beam_profile=beam_profile,
                r_min=beam_radius_mm / 50 if beam_radius_mm > 0 else 1e-3 * h, r_max=r_max,
                pitch_mm=h, engine="mc" if orders == "all" else "auto", photons=ms_photons, seed=ms_seed,
                screen_weights=None if response_fn is None else _screen_weight_table(response_fn),
            )
    spot = {c: float(forward.unscattered_power(depth_mm=depth_mm, sigma_t=st[c], power=power)) for c in channels}

    if camera is not None:
        irradiance = render_screen_camera(
            tabs, camera=camera, beam_center_mm=beam_mm, cfa_pattern=cfa_pattern, spot_power=spot,
            beam_radius_mm=beam_radius_mm, beam_profile=beam_profile,
        )
    else:
        irradiance = render_screen(
            tabs, width=width, height=height, pixel_pitch_mm=h, center_px=(cx, cy), cfa_pattern=cfa_pattern,
            spot_power=spot, beam_radius_mm=beam_radius_mm, beam_profile=beam_profile,
        )

    probe = SensorModel(black_level=black_level, white_level=white_level, cfa_pattern=cfa_pattern)
    full_scale = white_level - max(probe.black_levels().values())
    r_ref = _spot_extent_mm(beam_radius_mm, beam_profile) + 3 * h
    halo_ref = max(float(tabs[c](np.array([r_ref]), 0.0)[0]) for c in channels)
    if gain is None:
        if not halo_ref > 0:
            raise ValueError("cannot choose a gain: the halo is zero at the reference radius; pass gain")
        gain = 0.5 * full_scale / (halo_ref * max(times))
    sensor = SensorModel(
        gain=gain, e_per_dn=e_per_dn, read_noise_dn=read_noise_dn, black_level=black_level,
        white_level=white_level, dark_current_dn_per_s=dark_current_dn_per_s, cfa_pattern=cfa_pattern,
        camera_model=camera_model,
    )
    frames = expose_bracket(irradiance, sensor=sensor, exposure_times_s=times, seed=seed)
    darks = (
        [dark_frame(sensor, width=width, height=height, exposure_time_s=t, seed=seed, index=i)
         for i, t in enumerate(times)]
        if dark else []
    )

    medium = schemas.Medium(
        slug=medium_slug, name=f"synthetic medium ({', '.join(sorted(set(specs.values())))})",
        coefficients={schemas.Channel(c): schemas.ChannelCoefficients(sigma_t=st[c], sigma_s=ss[c])
                      for c in channels},
    )
    calibration = schemas.RigCalibration(
        rig_id=rig_id, depth_mm=depth_mm, pixel_pitch_mm=h, beam_radius_mm=beam_radius_mm,
        camera_model=camera_model, beam_center_px=(cx, cy), read_noise_dn=read_noise_dn,
        gain_e_per_dn=e_per_dn,
    )
    if camera is not None or response_fn is not None:
        # the rig's true calibration: the camera's exact mapping and the screen's response
        update: dict[str, Any] = {}
        if camera is not None:
            mapping = camera.as_mapping()
            update.update(mapping=mapping, pixel_pitch_mm=mapping.pitch_center_mm)
        if response_fn is not None:
            th = np.linspace(0.0, math.pi / 2, 91)
            update["screen_response"] = schemas.ScreenResponse(
                theta=th.tolist(), values=np.asarray(response_fn(th), float).tolist(), sigma=[0.0] * th.size,
                theta_min=0.0, theta_max=math.pi / 2, model=f"truth:{response_spec}",
            )
        calibration = calibration.model_copy(update=update)
    r_probe = np.geomspace(max(h / 10, 1e-3), r_max, 256)
    truth: dict[str, Any] = {
        "kind": "phasecat-synthetic-truth",
        "version": 1,
        "channels": channels,
        "normalization": "unit_sphere",
        "phase_spec": specs,
        "phase": {c: _truth_table(models[c], c, specs[c]) for c in channels},
        "coefficients": {c: {"sigma_t": st[c], "sigma_s": ss[c]} for c in channels},
        "medium": medium.model_dump(mode="json"),
        "calibration": calibration.model_dump(mode="json"),
        "geometry": {
            "width": width, "height": height, "pixel_pitch_mm": h, "depth_mm": float(depth_mm),
            "beam_center_px": [cx, cy],
            "pixel_convention": "pixel centres at integer (x = column, y = row) coordinates",
            "cfa_pattern": cfa_pattern,
        },
        "beam": {
            "power": float(power), "radius_mm": float(beam_radius_mm), "profile": beam_profile,
            "unscattered_power": spot,
        },
        "sensor": {**sensor.to_dict(), "gain_unit": "DN per (power/mm²·s)", "e_per_dn_unit": "e-/DN"},
        "exposures_s": times,
        "seed": seed,
        "profile": {
            "source": source,
            "r_mm": r_probe.tolist(),
            "irradiance": {c: tabs[c](r_probe, 0.0).tolist() for c in channels},
            "unit": "power/mm² (per the beam's power unit)",
        },
        "saturated_fraction": [float(np.mean(f >= white_level)) for f in frames],
    }
    if camera is not None:
        truth["camera"] = camera.to_dict()
        truth["geometry"]["beam_center_mm"] = list(beam_mm)
        truth["geometry"]["pixel_pitch_mm_nominal"] = float(camera.pitch_mm)
    if response_fn is not None:
        truth["screen_response"] = {"spec": response_spec}
    return SynthFrameSet(frames=frames, exposure_times_s=times, darks=darks, irradiance=irradiance,
                         sensor=sensor, truth=truth)


# ---------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class WrittenFrameSet:
    frames: list[Path]
    darks: list[Path]
    sidecar: Path



def write_frame_set(out: str | os.PathLike[str], frame_set: SynthFrameSet) -> WrittenFrameSet:
    """Write the frames as DNG plus a JSON sidecar with the truth.

    ``out`` is a file name ``NAME.dng`` (one exposure → ``NAME.dng``; several → ``NAME_e0.dng``,
    ``NAME_e1.dng``…; darks ``NAME_dark.dng`` / ``NAME_dark_e0.dng``…; sidecar ``NAME.json``) or a
    directory (``frame`` is the name).  The sidecar lists every file with its exposure time and sha256.
    """
    target = Path(out)
    if target.suffix.lower() == ".dng":
        directory, stem = target.parent, target.stem
    else:
        directory, stem = target, "frame"
    directory.mkdir(parents=True, exist_ok=True)
    sensor = frame_set.sensor
    n = len(frame_set.frames)
    blacks = sensor.black_levels()

    def write(kind: str, i: int, cfa: np.ndarray, t: float) -> Path:
        suffix = ("" if n == 1 else f"_e{i}")
        path = directory / f"{stem}{'_dark' if kind == 'dark' else ''}{suffix}.dng"
        write_dng(path, cfa, cfa_pattern=sensor.cfa_pattern, black_level=blacks,
                  white_level=sensor.white_level, exposure_time_s=t, camera_model=sensor.camera_model)
        return path

    frames = [write("signal", i, f, t) for i, (f, t) in enumerate(zip(frame_set.frames,
                                                                      frame_set.exposure_times_s, strict=True))]
    darks = [write("dark", i, f, t) for i, (f, t) in enumerate(zip(frame_set.darks,
                                                                   frame_set.exposure_times_s, strict=False))]
    truth = dict(frame_set.truth)
    truth["frames"] = [
        {"file": p.name, "exposure_time_s": t, "role": "signal", "sha256": file_sha256(p)}
        for p, t in zip(frames, frame_set.exposure_times_s, strict=True)
    ]
    truth["darks"] = [
        {"file": p.name, "exposure_time_s": t, "role": "dark", "sha256": file_sha256(p)}
        for p, t in zip(darks, frame_set.exposure_times_s, strict=False)
    ]
    sidecar = directory / f"{stem}.json"
    sidecar.write_text(json.dumps(truth, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    return WrittenFrameSet(frames=frames, darks=darks, sidecar=sidecar)


# ---------------------------------------------------------------------------
# Frames through a camera: lens distortion, tilt, vignetting; chessboards and flat fields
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


def render_chessboard(
    camera: Any,
    *,
    pattern: tuple[int, int],
    square_mm: float,
    origin_mm: tuple[float, float] = (0.0, 0.0),
    angle_deg: float = 0.0,
    white: float = 0.85,
    black: float = 0.05,
    background: float = 0.5,
    supersample: int = 8,
) -> np.ndarray:
    """Relative radiance (0…1) that ``camera`` records of a chessboard lying on the screen, times
    vignetting: ``pattern`` = inner corners (columns, rows), so (columns + 1) × (rows + 1) squares,
    with a white margin of one square; corner (i, j) of the inner grid lies at
    origin + R(angle)·(i, j)·square_mm.  Outside the board the screen shows ``background``."""
    cols, rows_n = (int(p) for p in pattern)
    if cols < 2 or rows_n < 2:
        raise ValueError(f"pattern must have at least 2x2 inner corners, got {pattern!r}")
    if not (math.isfinite(square_mm) and square_mm > 0):
        raise ValueError(f"square_mm must be positive, got {square_mm!r}")
    ca, sa = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    ox, oy = (float(v) for v in origin_mm)
    offs = (np.arange(supersample) + 0.5) / supersample - 0.5
    out = np.zeros((camera.height, camera.width))
    vig = np.zeros((camera.height, camera.width))
    for r0 in range(0, camera.height, _ROW_BLOCK // 4):
        rr = np.arange(r0, min(camera.height, r0 + _ROW_BLOCK // 4))
        u, v, XY, vg = _camera_grid(camera, rr)
        vig[rr] = vg
        # a pixel's footprint is the affine image of its square (the mapping's scale ≫ a pixel)
        J = camera.jacobian(u, v)
        acc = np.zeros(u.shape)
        for dv in offs:
            for du in offs:
                X = XY[..., 0] + J[..., 0, 0] * du + J[..., 0, 1] * dv - ox
                Y = XY[..., 1] + J[..., 1, 0] * du + J[..., 1, 1] * dv - oy
                # board coordinates in squares; inner corner (0, 0) at the origin
                bx = (ca * X + sa * Y) / square_mm
                by = (-sa * X + ca * Y) / square_mm
                inside = (bx >= -1) & (bx < cols) & (by >= -1) & (by < rows_n)
                margin = (bx >= -2) & (bx < cols + 1) & (by >= -2) & (by < rows_n + 1)
                dark = ((np.floor(bx).astype(np.int64) + np.floor(by).astype(np.int64)) % 2) == 0
                acc += np.where(inside, np.where(dark, black, white), np.where(margin, white, background))
        out[rr] = acc / supersample**2
    return out * vig


def synthesize_chessboard_frame(
    camera: Any,
    *,
    pattern: tuple[int, int] = (11, 8),
    square_mm: float = 15.0,
    origin_mm: tuple[float, float] | None = None,
    angle_deg: float = 1.5,
    exposure_s: float = 1 / 25,
    seed: int | None = 0,
    e_per_dn: float = 3.0,
    read_noise_dn: float = 2.0,
    black_level: float = 512,
    white_level: int = WHITE_LEVEL_14BIT,
    cfa_pattern: str = "RGGB",
    camera_model: str = "Phasecat Synthetic 14-bit",
) -> SynthFrameSet:
    """A RAW frame of a chessboard lying on the screen, seen through ``camera`` (lit evenly; the
    white squares at 60 % of full scale before vignetting).  ``origin_mm`` None centres the board
    on the screen point the camera's axis meets.  The truth holds the camera and the board."""
    cols, rows_n = (int(p) for p in pattern)
    if origin_mm is None:
        sx, sy = camera.screen_center_mm
        ca, sa = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
        hx, hy = 0.5 * (cols - 1) * square_mm, 0.5 * (rows_n - 1) * square_mm
        origin_mm = (sx - (ca * hx - sa * hy), sy - (sa * hx + ca * hy))
    radiance = render_chessboard(camera, pattern=(cols, rows_n), square_mm=square_mm, origin_mm=origin_mm,
                                 angle_deg=angle_deg)
    probe = SensorModel(black_level=black_level, white_level=white_level, cfa_pattern=cfa_pattern)
    full = white_level - max(probe.black_levels().values())
    gain = 0.6 * full / (0.85 * exposure_s)
    sensor = SensorModel(gain=gain, e_per_dn=e_per_dn, read_noise_dn=read_noise_dn, black_level=black_level,
                         white_level=white_level, cfa_pattern=cfa_pattern, camera_model=camera_model)
    frame = expose(radiance, sensor=sensor, exposure_time_s=exposure_s, rng=_frame_rng(seed, 2, 0))
    truth = {
        "kind": "phasecat-synthetic-chessboard", "version": 1,
        "camera": camera.to_dict(),
        "board": {"pattern": [cols, rows_n], "square_mm": float(square_mm), "origin_mm": list(origin_mm),
                  "angle_deg": float(angle_deg)},
        "sensor": sensor.to_dict(),
        "geometry": {"width": camera.width, "height": camera.height, "cfa_pattern": cfa_pattern,
                     "pixel_convention": "pixel centres at integer (x = column, y = row) coordinates"},
    }
    return SynthFrameSet(frames=[frame], exposure_times_s=[float(exposure_s)], darks=[], irradiance=radiance,
                         sensor=sensor, truth=truth)


def synthesize_flat_frame(
    camera: Any,
    *,
    level: float = 0.5,
    exposure_s: float = 1 / 25,
    frames: int = 1,
    seed: int | None = 0,
    e_per_dn: float = 3.0,
    read_noise_dn: float = 2.0,
    black_level: float = 512,
    white_level: int = WHITE_LEVEL_14BIT,
    cfa_pattern: str = "RGGB",
) -> np.ndarray:
    """A flat field through ``camera``: an evenly lit screen at ``level`` of full scale (before
    vignetting), the mean of ``frames`` exposures (less noise), as a uint16 CFA mosaic."""
    u, v = np.meshgrid(np.arange(camera.width, dtype=float), np.arange(camera.height, dtype=float))
    vig = camera.vignetting_factor(u, v)
    probe = SensorModel(black_level=black_level, white_level=white_level, cfa_pattern=cfa_pattern)
    full = white_level - max(probe.black_levels().values())
    sensor = SensorModel(gain=level * full / exposure_s, e_per_dn=e_per_dn, read_noise_dn=read_noise_dn,
                         black_level=black_level, white_level=white_level, cfa_pattern=cfa_pattern)
    acc = np.zeros(vig.shape)
    for i in range(frames):
        acc += expose(vig, sensor=sensor, exposure_time_s=exposure_s, rng=_frame_rng(seed, 3, i))
    return np.asarray(np.clip(np.rint(acc / frames), 0, white_level), dtype=np.uint16)
