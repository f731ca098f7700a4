"""An exposure bracket for the rig, proposed from one RAW test shot.

The extraction needs the unscattered spot unsaturated in the shortest frame (its power normalises the
curve and gives σt) and enough signal at the widest angle wanted in the longest frame (the halo there is
fainter than the spot by many orders of magnitude).  Both scale linearly with the exposure time, so one
test shot at a known time t₀ fixes the bracket: with the RAW black level b, the white level w and the
range w − b,

    t_short = t₀ · f_spot · (w − b) / peak,     t_long = t₀ · f_halo · (w − b) / halo(r),

where ``peak`` is the brightest sample of the spot above black and ``halo(r)`` the mean level above
black of the weakest colour channel on the ring at the widest radius.  Between them the frames step by at
most ``max_step`` (so that neighbours share unsaturated samples for the merge), and every time is
rounded to the camera's ⅓-stop shutter speeds: the shortest down, the longest up, the others to the
nearest.  A spot saturated in the test shot has an unknown peak: the shortest time is then put three
stops below where it would just reach the white level, and the proposal says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

__all__ = ["SHUTTER_SPEEDS", "BracketProposal", "propose_bracket", "shutter_label"]

#: The ⅓-stop shutter speeds of a camera, 1/8000 s to 30 s, as the camera shows them.
SHUTTER_SPEEDS: tuple[str, ...] = (
    "1/8000", "1/6400", "1/5000", "1/4000", "1/3200", "1/2500", "1/2000", "1/1600", "1/1250", "1/1000",
    "1/800", "1/640", "1/500", "1/400", "1/320", "1/250", "1/200", "1/160", "1/125", "1/100", "1/80",
    "1/60", "1/50", "1/40", "1/30", "1/25", "1/20", "1/15", "1/13", "1/10", "1/8", "1/6", "1/5", "1/4",
    "0.3", "0.4", "0.5", "0.6", "0.8", "1", "1.3", "1.6", "2", "2.5", "3.2", "4", "5", "6", "8", "10",
    "13", "15", "20", "25", "30",
)
_SPEEDS_S = np.array([float(Fraction(s)) for s in SHUTTER_SPEEDS])

#: Samples on the ring at the widest radius needed for a mean level.
MIN_RING_SAMPLES = 50

#: Stops below the white level at which the shortest frame is put when the test shot's spot saturates.
SATURATED_SPOT_STOPS = 3

#: The halo just outside the spot (3 px beyond its edge) may reach this fraction of the RAW range in the
#: longest frame: the extraction needs it unsaturated there (a saturated ring around the spot hides the
#: small angles of every frame merged with it).
NEAR_HALO_FRACTION = 0.5


def shutter_label(t: float) -> str:
    """``t`` seconds as a camera shows it: the standard speed when it is one, else a short decimal."""
    k = int(np.argmin(np.abs(np.log(_SPEEDS_S / t))))
    if abs(math.log(_SPEEDS_S[k] / t)) < 1e-6:
        return SHUTTER_SPEEDS[k]
    return f"1/{1 / t:.4g}" if t < 1 else f"{t:.4g}"


@dataclass(frozen=True)
class BracketProposal:
    """The proposed exposure times (s) and what they rest on: levels in DN above black, the spot's peak in
    the shot it was taken from (the shortest that records it unsaturated), the ring's in the longest shot."""

    exposures_s: tuple[float, ...]
    test_exposures_s: tuple[float, ...]
    black_level: float
    white_level: float
    spot_center_px: tuple[float, float]
    spot_peak_dn: float
    spot_saturated: bool
    radius_px: float
    theta_deg: float | None
    halo_dn: float
    halo_std_dn: float
    halo_detected: bool
    spot_fraction_shortest: float
    halo_fraction_longest: float
    near_radius_px: float = 0.0
    limited_by_near_halo: bool = False
    warnings: tuple[str, ...] = ()

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(shutter_label(t) for t in self.exposures_s)

    @property
    def option(self) -> str:
        """The bracket as ``--exposures`` takes it: ``1/500,1/50,1/5``."""
        return ",".join(self.labels)

    def as_dict(self) -> dict[str, Any]:
        out = dict(vars(self))
        out["spot_center_px"] = list(self.spot_center_px)
        out["exposures_s"] = list(self.exposures_s)
        out["test_exposures_s"] = list(self.test_exposures_s)
        out["warnings"] = list(self.warnings)
        out["labels"] = list(self.labels)
        out["exposures"] = self.option
        return out


def _check_fraction(name: str, value: float) -> None:
    if not (math.isfinite(value) and 0 < value < 1):
        raise ValueError(f"{name} must lie between 0 and 1 (a fraction of the RAW range), got {value!r}")


def _ring_radius(shape: tuple[int, int], cx: float, cy: float, *, radius_px: float | None,
                 theta_max_deg: float | None, depth_mm: float | None, pixel_pitch_mm: float | None) -> float:
    """The widest radius (px) about the spot: given, from θ (with L and the pitch), else the largest
    circle inside the frame."""
    h, w = shape
    inside = min(cx, cy, w - 1 - cx, h - 1 - cy)
    if theta_max_deg is not None:
        if radius_px is not None:
            raise ValueError("give the widest angle as --theta-max-deg or as --radius-px, not both")
        if depth_mm is None or pixel_pitch_mm is None:
            raise ValueError("--theta-max-deg needs --depth-mm and --pixel-pitch-mm (to place the angle on the screen)")
        if not (math.isfinite(theta_max_deg) and 0 < theta_max_deg < 90):
            raise ValueError(f"--theta-max-deg must lie between 0 and 90°, got {theta_max_deg!r}")
        if not (depth_mm > 0 and pixel_pitch_mm > 0):
            raise ValueError(f"--depth-mm and --pixel-pitch-mm must be positive, got {depth_mm!r} and {pixel_pitch_mm!r}")
        radius_px = depth_mm * math.tan(math.radians(theta_max_deg)) / pixel_pitch_mm
    if radius_px is None:
        return 0.95 * inside
    if not (math.isfinite(radius_px) and radius_px > 0):
        raise ValueError(f"the widest radius must be a positive number of pixels, got {radius_px!r}")
    return float(radius_px)


def _ring_level(signal: np.ndarray, chmap: np.ndarray, cx: float, cy: float, r: float, *,
                brightest: bool = False) -> tuple[float, float]:
    """Mean level above black (DN) on the ring at ``r`` px and its standard error, of the weakest channel
    (``brightest``: of the brightest)."""
    h, w = signal.shape
    half = max(2.0, 0.02 * r)
    y0, y1 = max(0, int(cy - r - half)), min(h, int(cy + r + half) + 1)
    x0, x1 = max(0, int(cx - r - half)), min(w, int(cx + r + half) + 1)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    rr = np.hypot(xx - cx, yy - cy)
    ring = np.abs(rr - r) <= half
    sub, ch = signal[y0:y1, x0:x1][ring], chmap[y0:y1, x0:x1][ring]
    best: tuple[float, float] | None = None
    for c in np.unique(ch):
        v = sub[ch == c]
        if v.size < MIN_RING_SAMPLES:
            continue
        level = (float(np.mean(v)), float(np.std(v)) / math.sqrt(v.size))
        if best is None or (level[0] > best[0] if brightest else level[0] < best[0]):
            best = level
    if best is None:
        raise ValueError(f"the ring at r = {r:.0f} px about the spot lies (almost) outside the frame "
                         f"({w}x{h}); ask for a smaller angle or radius")
    return best


def _round_bracket(t_short: float, t_long: float, max_step: float) -> tuple[float, ...]:
    """Geometric steps of at most ``max_step`` from t_short to t_long, on the ⅓-stop speeds."""
    lo = _SPEEDS_S[_SPEEDS_S <= t_short * (1 + 1e-9)]
    if lo.size == 0:
        raise ValueError(f"the shortest exposure would be {t_short:.3g} s, below the camera's 1/8000 s: lower "
                         "the beam power or put a neutral-density filter in the beam")
    first = float(lo[-1])
    hi = _SPEEDS_S[_SPEEDS_S >= t_long * (1 - 1e-9)]
    last = float(hi[0]) if hi.size else float(_SPEEDS_S[-1])
    if last <= first:
        return (first,)
    n = max(1, math.ceil(math.log(last / first) / math.log(max_step) - 1e-9))
    times = [first]
    for k in range(1, n):
        target = first * (last / first) ** (k / n)
        times.append(float(_SPEEDS_S[int(np.argmin(np.abs(np.log(_SPEEDS_S / target))))]))
    times.append(last)
    return tuple(sorted(set(times)))


def _decoded(shots: Any, exposure_time_s: float | None) -> list[Any]:
    """The test shots as RAW frames with their exposure times, shortest first."""
    # lazy: the RAW reader (LibRaw)
    from phasecat.pipelines.rawio import RawFrame, load_frame

    items = list(shots) if isinstance(shots, (list, tuple)) else [shots]
    if not items:
        raise ValueError("no test shot given")
    if exposure_time_s is not None and len(items) > 1:
        raise ValueError("an exposure time can be given for one test shot only (several must carry theirs)")
    frames = [load_frame(item, exposure_time_s=exposure_time_s) for item in items]
    for fr in frames:
        if not isinstance(fr, RawFrame):
            raise ValueError(f"{fr.source}: a test shot must be a RAW file (its white and black levels set the bracket)")
        if fr.exposure_time_s is None:
            raise ValueError(f"{fr.source}: the exposure time of the test shot is unknown; give it (--exposure)")
        if fr.shape != frames[0].shape:
            raise ValueError(f"{fr.source}: its size differs from {frames[0].source}'s: test shots of one camera")
    return sorted(frames, key=lambda f: float(f.exposure_time_s))


def propose_bracket(
    shots: Any,
    *,
    exposure_time_s: float | None = None,
    radius_px: float | None = None,
    theta_max_deg: float | None = None,
    depth_mm: float | None = None,
    pixel_pitch_mm: float | None = None,
    spot_fraction: float = 0.5,
    halo_fraction: float = 0.02,
    max_step: float = 10.0,
) -> BracketProposal:
    """Propose an exposure bracket from RAW test shots of the sample (the beam on).

    One shot may do; with several (a short one for the spot, a long one for the wide angles) the spot's
    peak comes from the shortest shot that records it unsaturated and the ring's level from the longest
    shot, each scaled by its own exposure time.

    Args:
        shots: the test shot or shots (RAW paths, their bytes or decoded ``RawFrame`` objects).
        exposure_time_s: the shot's exposure time when the file does not carry it (one shot only).
        radius_px / theta_max_deg: the widest radius (px about the spot) or angle wanted (° in the liquid,
            with ``depth_mm`` and ``pixel_pitch_mm``); default the largest circle inside the frame.
        spot_fraction: the spot's peak in the shortest frame, as a fraction of the RAW range.
        halo_fraction: the level wanted at the widest radius in the longest frame, same unit.
        max_step: the largest ratio between neighbouring exposure times.

    Raises:
        ValueError: in one line, for bad options, a shot that is not RAW or has no visible spot, or a
            bracket the camera cannot take.
    """
    _check_fraction("spot_fraction", spot_fraction)
    _check_fraction("halo_fraction", halo_fraction)
    if not (math.isfinite(max_step) and max_step > 1.5):
        raise ValueError(f"max_step must be a ratio above 1.5 between neighbouring exposures, got {max_step!r}")
    # lazy: the beam finder (SciPy)
    from phasecat.pipelines.extract.center import find_beam_center

    frames = _decoded(shots, exposure_time_s)
    bc = find_beam_center(frames)
    r = _ring_radius(frames[0].shape, bc.x, bc.y, radius_px=radius_px, theta_max_deg=theta_max_deg,
                     depth_mm=depth_mm, pixel_pitch_mm=pixel_pitch_mm)
    spot: tuple[float, float, bool] | None = None  # (peak DN, its shot's time, saturated)
    for fr in frames:
        signal = _above_black(fr)
        peak = float(np.partition(signal.ravel(), -5)[-5])  # the fifth brightest: a few hot pixels do not count
        saturated = int(np.count_nonzero(fr.cfa >= fr.white_level)) >= 3
        if spot is None or (spot[2] and not saturated):
            spot = (peak, float(fr.exposure_time_s), saturated)
    assert spot is not None
    t_cap, near_px = _near_halo_cap(frames, bc.x, bc.y)
    longest = frames[-1]
    t_ring = float(longest.exposure_time_s)
    halo, halo_se = _ring_level(_above_black(longest), longest.channel_map, bc.x, bc.y, r)
    black = float(np.max(longest.raw_black)) if longest.raw_black else 0.0
    span = float(longest.white_level) - black
    warnings: list[str] = []
    peak, t_spot, saturated = spot
    if saturated:
        t_short = t_spot * spot_fraction / 2.0**SATURATED_SPOT_STOPS
        warnings.append(f"the spot saturates every test shot, so its peak is unknown: the shortest exposure is "
                        f"put {SATURATED_SPOT_STOPS} stops below the white level; check it is unsaturated (or "
                        "add a shorter test shot)")
    else:
        t_short = t_spot * spot_fraction * span / peak
    detected = halo > 3.0 * halo_se and halo > 0
    level = halo if detected else max(3.0 * halo_se, 0.5)
    t_long = t_ring * halo_fraction * span / level
    theta = None if depth_mm is None or pixel_pitch_mm is None else math.degrees(math.atan(r * pixel_pitch_mm / depth_mm))
    where = f"r = {r:.0f} px" + (f" (θ = {theta:.1f}°)" if theta is not None else "")
    if not detected:
        warnings.append(f"at {where} the test shot shows no light above the noise (≤ {level:.2g} DN): the "
                        f"longest exposure is a lower bound; add a test shot that long and run this again")
    limited = t_cap is not None and t_cap < t_long
    if t_cap is not None and limited:
        warnings.append(f"at {where} the longest exposure would be {t_long:.3g} s, but the halo just outside the "
                        f"spot (r = {near_px:.0f} px) saturates beyond {t_cap:.3g} s: the bracket stops there, where "
                        f"that ring reaches {100 * halo_fraction * t_cap / t_long:.2g} % of the range (its radial bins "
                        "average many samples; --halo-fraction says what is enough)")
        t_long = t_cap
    if t_long > _SPEEDS_S[-1]:
        warnings.append(f"at {where} the longest exposure would be {t_long:.3g} s; the bracket stops at 30 s, "
                        f"where that ring reaches {100 * halo_fraction * _SPEEDS_S[-1] / t_long:.2g} % of the range")
    times = _round_bracket(t_short, t_long, max_step)
    return BracketProposal(
        exposures_s=times, test_exposures_s=tuple(float(f.exposure_time_s) for f in frames), black_level=black,
        white_level=float(longest.white_level), spot_center_px=(float(bc.x), float(bc.y)), spot_peak_dn=peak,
        spot_saturated=saturated, radius_px=r, theta_deg=theta, halo_dn=halo,
        halo_std_dn=halo_se, halo_detected=detected,
        spot_fraction_shortest=(span if saturated else peak) * times[0] / t_spot / span,
        halo_fraction_longest=level * times[-1] / t_ring / span, near_radius_px=near_px,
        limited_by_near_halo=limited, warnings=tuple(warnings))


def _near_halo_cap(frames: list[Any], cx: float, cy: float) -> tuple[float | None, float]:
    """The longest exposure (s) at which the halo 3 px beyond the spot's edge stays at
    :data:`NEAR_HALO_FRACTION` of the range, from the longest shot that records that ring unsaturated
    (None when none does), and that ring's radius (px)."""
    short = frames[0]
    sig = _above_black(short)
    peak = float(np.partition(sig.ravel(), -5)[-5])
    # the spot's radius: the disc of the samples above half its peak (each sample one pixel), plus blur
    r_spot = math.sqrt(float(np.count_nonzero(sig >= 0.5 * peak)) / math.pi)
    r_near = r_spot + 3.0 + 3.0
    for fr in reversed(frames):
        signal = _above_black(fr)
        span = float(fr.white_level) - (float(np.max(fr.raw_black)) if fr.raw_black else 0.0)
        try:
            level, se = _ring_level(signal, fr.channel_map, cx, cy, r_near, brightest=True)
        except ValueError:
            return None, r_near
        yy, xx = np.indices(fr.shape)
        ring = np.abs(np.hypot(xx - cx, yy - cy) - r_near) <= 2.0
        if np.any(fr.cfa[ring] >= fr.white_level) or not level > 3.0 * se:
            continue
        return float(fr.exposure_time_s) * NEAR_HALO_FRACTION * span / level, r_near
    return None, r_near


def _above_black(fr: Any) -> np.ndarray:
    """The mosaic in DN above each sample's black level (float32)."""
    lut = np.zeros(max(int(fr.raw_colors.max()) + 1, len(fr.raw_black)), np.float32)
    lut[: len(fr.raw_black)] = fr.raw_black
    return np.asarray(fr.cfa.astype(np.float32) - lut[fr.raw_colors])
