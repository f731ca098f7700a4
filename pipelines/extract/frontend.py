"""The front end that extraction and the screen-response calibration share: from decoded frames
to selected radial bins.

Beam centre (the rig's or the frames'), region of interest and bin width, the merged mosaic, radial
profiles per channel, the unscattered spot (its edge, and its radius when the rig's is unset or off),
the lattice correction of the inner bins, and the choice of the bins that enter an estimate.  The
extraction adds its own noise terms to the profiles (:func:`add_spot_noise_model`,
:func:`add_center_error`); the reference frame of a clear-water measurement has its own, smaller
front end (:func:`reference_profiles`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from phasecat.schemas import RigCalibration

from .binning import RadialProfile, radial_profiles
from .center import find_beam_center
from .frames import LinearFrame, Mosaic, RawFrame, check_signal, merge
from .geometry import ScreenGeometry, screen_geometry
from .spot import SpotMeasurement, correct_lattice_sampling, measure_spot

#: Index of each colour channel in the profiles and the mosaic's channel map.
CH_INDEX = {"R": 0, "G": 1, "B": 2}

#: Relative difference between the calibrated and the measured beam radius above which the measured
#: one is used (the second moment of a sampled disc is good to a few per cent).
BEAM_RADIUS_TOLERANCE = 0.15

#: Fewest samples a bin needs to give a usable variance.
MIN_BIN_COUNT = 12


@dataclass
class Selection:
    """The bins of one channel that enter the estimate (radii in mm, values in profile units)."""

    lo: np.ndarray
    hi: np.ndarray
    r: np.ndarray
    y: np.ndarray
    se: np.ndarray
    index: np.ndarray
    r_core: float
    halo_saturated_to: float


@dataclass
class FrontEnd:
    """What the front end found in one capture.

    ``calibration`` carries the beam radius used (the measured one when the rig's is unset or off by
    more than the tolerance: ``radius_measured``); ``beam_radius_rig_mm`` is the rig's own.  Centre and box in pixels,
    lengths in mm.
    """

    calibration: RigCalibration
    beam_radius_rig_mm: float
    radius_measured: bool
    geom: ScreenGeometry | None
    center: tuple[float, float]
    center_std_px: float
    pitch_mm: float
    r_max_mm: float
    bin_mm: float
    box: tuple[int, int, int, int]
    mosaic: Mosaic
    profiles: dict[int, RadialProfile]
    spot: SpotMeasurement
    spot_mm: float


def spot_extent_mm(calibration: RigCalibration, pitch: float) -> float:
    """Radius (mm) the unscattered spot covers: the beam's disc plus three pixels ``pitch`` (mm) of blur."""
    # disc edge plus a few pixels of blur (screen, optics, sub-pixel centre error)
    return float(calibration.beam_radius_mm) + 3.0 * pitch


def screen_response(calibration: RigCalibration) -> Callable[[np.ndarray], np.ndarray] | None:
    """T(θ) of the rig's screen, θ in rad (None: T = 1)."""
    from phasecat.pipelines.calibration.response import response_function

    return response_function(calibration.screen_response)


def beam_center(decoded: list[RawFrame | LinearFrame], calibration: RigCalibration) -> tuple[float, float, float]:
    """The beam centre: the rig's when it gives one, else found in the frames.

    Returns
    -------
    tuple of float
        (x, y, 1σ) in pixels; σ = 0 for the rig's own centre.

    Raises
    ------
    ValueError
        When the rig's centre lies outside the frame.
    """
    h, w = decoded[0].shape
    if calibration.beam_center_px is not None:
        cx, cy = (float(v) for v in calibration.beam_center_px)
        if not (-0.5 <= cx <= w - 0.5 and -0.5 <= cy <= h - 0.5):
            raise ValueError(f"beam_center_px = ({cx}, {cy}) lies outside the {w}x{h} frame")
        return cx, cy, 0.0
    bc = find_beam_center(decoded)
    return bc.x, bc.y, bc.std_px


def region_of_interest(
    calibration: RigCalibration, geom: ScreenGeometry | None, center: tuple[float, float], size: tuple[int, int],
    pitch: float, *, roi_radius_mm: float | None, radial_bin_mm: float | None,
) -> tuple[float, float, tuple[int, int, int, int]]:
    """The screen, the requested radius and the frame around ``center`` (px) of a ``size`` (w, h) frame.

    Returns
    -------
    tuple
        (r_max in mm, bin width in mm — ``radial_bin_mm`` or automatic —, box (y0, y1, x0, x1) in px).

    Raises
    ------
    ValueError
        When the region holds fewer than 10 radial bins.
    """
    cx, cy = center
    w, h = size
    far = max(math.hypot(x - cx, y - cy) for x, y in ((0, 0), (w - 1, 0), (0, h - 1), (w - 1, h - 1))) * pitch
    if geom is not None:
        far = geom.far_mm((cx, cy))
    r_max = far
    for lim in (calibration.screen_radius_mm, roi_radius_mm):
        if lim is not None:
            r_max = min(r_max, float(lim))
    bin_mm = float(radial_bin_mm) if radial_bin_mm else max(2.0 * pitch, r_max / 300.0)
    if r_max < 10 * bin_mm:
        raise ValueError(f"region of interest radius {r_max:.3g} mm is under 10 radial bins of {bin_mm:.3g} mm")
    rp = r_max / pitch + 1
    box = (
        max(0, int(math.floor(cy - rp))), min(h, int(math.ceil(cy + rp)) + 1),
        max(0, int(math.floor(cx - rp))), min(w, int(math.ceil(cx + rp)) + 1),
    ) if geom is None else geom.box((cx, cy), r_max)
    return r_max, bin_mm, box


def front_end(
    decoded: list[RawFrame | LinearFrame],
    calibration: RigCalibration,
    *,
    channels: Sequence[str],
    margin: float,
    dark: Any = None,
    flat: Any = None,
    roi_radius_mm: float | None = None,
    radial_bin_mm: float | None = None,
    beam_radius_tolerance: float = BEAM_RADIUS_TOLERANCE,
    timings: dict[str, float] | None = None,
) -> FrontEnd:
    """From decoded frames to lattice-corrected radial profiles and the unscattered spot.

    Parameters
    ----------
    decoded : sequence
        The decoded frames of one capture (a bracket when several).
    calibration : RigCalibration
        The rig: pixel pitch, screen radius, beam radius (mm), mapping, beam centre, noise model.
    channels : sequence of str
        Channels to profile ("R", "G", "B").
    margin : float
        Saturation margin, DN.
    dark, flat : decoded frame, optional
        Dark frame and flat field.
    roi_radius_mm, radial_bin_mm : float, optional
        Largest radius used and bin width, mm (automatic when None).
    beam_radius_tolerance : float
        Relative difference from the rig's beam radius above which the measured one is used.
    timings : dict, optional
        Receives the seconds of "center", "merge" and "binning".

    Returns
    -------
    FrontEnd
        Centre, region, mosaic, profiles, spot and the calibration with the beam radius used.

    Raises
    ------
    ValueError
        For all-dark or saturated frames, a centre outside the frame, too small a region.
    """
    times = timings if timings is not None else {}
    t0 = time.perf_counter()
    check_signal(decoded, margin=margin)
    h, w = decoded[0].shape
    # calibrated rig: sample positions through the mapping
    geom = screen_geometry(calibration, (w, h))
    cx, cy, center_std = beam_center(decoded, calibration)
    times["center"] = time.perf_counter() - t0
    pitch = float(calibration.pixel_pitch_mm)
    if geom is not None:
        pitch = geom.pitch_at(cx, cy)  # the spot's neighbourhood sees the local pitch
    r_max, bin_mm, box = region_of_interest(calibration, geom, (cx, cy), (w, h), pitch,
                                            roi_radius_mm=roi_radius_mm, radial_bin_mm=radial_bin_mm)
    t0 = time.perf_counter()
    mosaic = merge(
        decoded, box, channels=channels, margin=margin, dark=dark, flat=flat,
        read_noise_dn=calibration.read_noise_dn, gain_e_per_dn=calibration.gain_e_per_dn,
    )
    times["merge"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    profiles = radial_profiles(
        mosaic, center_xy=(cx, cy), pixel_pitch_mm=pitch, bin_mm=bin_mm, r_max_mm=r_max,
        channels=tuple(CH_INDEX[c] for c in channels),
        radius_mm=None if geom is None else geom.radius_mm(box, (cx, cy)),
    )
    times["binning"] = time.perf_counter() - t0
    # the spot as the frames show it: an unset (0) or wrong beam radius would cut the spot power, let
    # the spot's edge into the halo bins and drop the beam convolution from the kernel
    spot = measure_spot(mosaic, profiles, center_xy=(cx, cy), pixel_pitch_mm=pitch,
                        max_mm=min(max(5.0, 3.0 * spot_extent_mm(calibration, pitch)), 0.25 * r_max))
    a_cal = float(calibration.beam_radius_mm)
    used = calibration
    if spot.radius_mm is not None and abs(spot.radius_mm - a_cal) > max(beam_radius_tolerance * a_cal, pitch):
        used = calibration.model_copy(update={"beam_radius_mm": float(spot.radius_mm)})
    spot_mm = max(spot_extent_mm(used, pitch), spot.edge_mm)
    correct_lattice_sampling(profiles, mosaic, center_xy=(cx, cy), pixel_pitch_mm=pitch, from_mm=spot_mm)
    return FrontEnd(calibration=used, beam_radius_rig_mm=a_cal, radius_measured=used is not calibration, geom=geom, center=(cx, cy),
                    center_std_px=center_std, pitch_mm=pitch, r_max_mm=r_max, bin_mm=bin_mm, box=box,
                    mosaic=mosaic, profiles=profiles, spot=spot, spot_mm=spot_mm)


def core_radius(fe: FrontEnd, beam_core_radius_mm: float | None = None) -> float:
    """Smallest radius (mm) a selected bin may start at: the spot, two bins, and any requested core."""
    return max(float(beam_core_radius_mm or 0.0), fe.spot_mm, 2.0 * fe.bin_mm)


def select_bins(
    prof: RadialProfile,
    *,
    r_core_min: float,
    r_max: float,
    spot_mm: float,
) -> Selection:
    """Usable bins: outside the core, inside r_max, enough samples, beyond every saturated bin.

    Parameters
    ----------
    prof : RadialProfile
        One channel's radial profile.
    r_core_min : float
        Smallest inner radius of a bin, mm (raised past saturated bins and the spot's steep blur).
    r_max : float
        Largest outer radius of a bin, mm.
    spot_mm : float
        Radius the unscattered spot covers, mm.

    Returns
    -------
    Selection
        The selected bins.
    """
    lo, hi = prof.edges_mm[:-1], prof.edges_mm[1:]
    sat_bins = np.nonzero(prof.saturated > 0)[0]
    halo_sat_to = float(hi[sat_bins[-1]]) if sat_bins.size else 0.0
    r_core = max(r_core_min, halo_sat_to)
    # a steep drop right outside the spot is the spot's own blur: move the core past it
    lm = np.log(np.maximum(prof.mean, 1e-300))
    lr = np.log(np.maximum(prof.r_mean_mm, 1e-300))
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = np.gradient(lm, lr)
    near = (lo < 3.0 * max(spot_mm, r_core)) & (lo >= r_core) & (prof.count >= MIN_BIN_COUNT)
    steep = np.nonzero(near & (slope < -8.0))[0]
    if steep.size:
        r_core = max(r_core, float(hi[steep[-1]]) + float(hi[0] - lo[0]))
    ok = (lo >= r_core - 1e-9) & (hi <= r_max + 1e-9) & (prof.count >= MIN_BIN_COUNT) & (prof.stderr > 0)
    idx = np.nonzero(ok)[0]
    return Selection(lo[idx], hi[idx], prof.r_mean_mm[idx], prof.mean[idx], prof.stderr[idx], idx, r_core, halo_sat_to)


def _pixel_box(shape: tuple[int, ...], cx: float, cy: float, half: float) -> tuple[int, int, int, int] | None:
    """(y0, y1, x0, x1) of the pixels within ``half`` (px) of (cx, cy), clipped to ``shape``; None when empty."""
    y0, y1 = max(0, int(cy - half)), min(int(shape[0]), int(cy + half) + 1)
    x0, x1 = max(0, int(cx - half)), min(int(shape[1]), int(cx + half) + 1)
    return (y0, y1, x0, x1) if y0 < y1 and x0 < x1 else None


def add_spot_noise_model(
    profiles: dict[int, RadialProfile], mosaic: Mosaic, center: tuple[float, float], pitch: float, bin_mm: float,
    spot_mm: float, e_per_dn: float, read_dn: float,
) -> None:
    """Per spot bin, Σ of the samples' modelled variances (DN/s)²: (x·Σt/gain + n·σ_read²)/(Σt)².

    Sets ``model_var_sum`` of every profile over the bins within ``spot_mm`` (mm) of ``center`` (px);
    ``pitch`` and ``bin_mm`` in mm, ``e_per_dn`` the gain (e⁻/DN), ``read_dn`` the read noise (DN).
    """
    n_in = int(math.ceil(spot_mm / bin_mm)) + 1
    cy0, cx0 = center[1] - mosaic.y0, center[0] - mosaic.x0
    box = _pixel_box(mosaic.shape, cx0, cy0, n_in * bin_mm / pitch + 2)
    if box is None:
        return
    ya, yb, xa, xb = box
    yy, xx = np.mgrid[ya:yb, xa:xb]
    k = (np.hypot(xx - cx0, yy - cy0) * (pitch / bin_mm)).astype(np.int64)
    ts_all = np.asarray(mosaic.time_sum, float)
    nu_all = np.asarray(mosaic.n_used, float)
    # Samples no exposure used have ts = 0; the floor keeps ts² representable (1e-300² underflows to 0 and
    # 0/0 warns), and those samples are never among `use`.
    ts = np.maximum(ts_all if ts_all.ndim == 0 else ts_all[ya:yb, xa:xb], 1e-30)
    nu = nu_all if nu_all.ndim == 0 else nu_all[ya:yb, xa:xb]
    for c, prof in profiles.items():
        if mosaic.channel_map is not None:
            vals = mosaic.values[ya:yb, xa:xb]
            use = mosaic.valid[ya:yb, xa:xb] & (mosaic.channel_map[ya:yb, xa:xb] == c) & (k < n_in)
        else:
            p = mosaic.plane_channels.index(c)
            vals = mosaic.values[p, ya:yb, xa:xb]
            use = mosaic.valid[p, ya:yb, xa:xb] & (k < n_in)
        var = (np.maximum(vals, 0.0) * ts / e_per_dn + nu * read_dn**2) / ts**2
        out = np.zeros(prof.mean.size)
        sums = np.bincount(k[use], weights=np.broadcast_to(var, use.shape)[use], minlength=n_in)[:n_in]
        out[: min(n_in, out.size)] = sums[: out.size]
        prof.model_var_sum = out


def add_center_error(
    prof: RadialProfile, center: tuple[float, float], std_mm: float, size: tuple[int, int], pitch: float
) -> None:
    """Widen each bin's standard error by what a centre error does to it.

    An annulus that the frame covers only in part is biased to first order, slope·δ·A, with A the
    length of the mean unit vector of its covered arc (0 for a full circle, 1 for a sliver).
    ``center`` in px, ``std_mm`` the centre's 1σ in mm, ``size`` (w, h) of the frame, ``pitch`` in mm.
    """
    w, h = size
    r = prof.r_mean_mm / pitch
    phi = np.linspace(0.0, 2 * math.pi, 256, endpoint=False)
    px = center[0] + r[:, None] * np.cos(phi)[None, :]
    py = center[1] + r[:, None] * np.sin(phi)[None, :]
    inside = (px >= -0.5) & (px <= w - 0.5) & (py >= -0.5) & (py <= h - 0.5)
    n = np.maximum(inside.sum(axis=1), 1)
    ax = (inside * np.cos(phi)[None, :]).sum(axis=1) / n
    ay = (inside * np.sin(phi)[None, :]).sum(axis=1) / n
    asym = np.hypot(ax, ay)
    slope = np.gradient(prof.mean, prof.r_mean_mm)
    # second order for every annulus: the smear of a centre error, δ²/4·(f″ + f′/r)
    curv = np.gradient(slope, prof.r_mean_mm) + slope / np.maximum(prof.r_mean_mm, 1e-9)
    extra = np.hypot(slope * std_mm * asym, 0.25 * std_mm**2 * curv)
    prof.stderr = np.hypot(prof.stderr, extra)


def reference_profiles(
    ref: Any, calibration: RigCalibration, chans: list[str], margin: float, bin_mm: float, r_max: float,
    *, flat: Any | None = None, sample_box: tuple[int, int, int, int] | None = None,
) -> dict[int, RadialProfile]:
    """Radial profiles of a clear-water reference frame (or a bracket of them, merged like the sample's),
    out to where its spot power is measured.

    Its own centre, the nominal pitch, the sample's bin width ``bin_mm`` (mm) and at most ``r_max``
    (mm); with the rig's noise model in the spot bins.  ``flat``: the sample's flat field, divided out
    here too over the sample's crop ``sample_box`` (the flat is normalised over the crop, so only the same
    crop gives the spot the same gain in both).
    """
    refs: list[Any] = list(ref) if isinstance(ref, (list, tuple)) else [ref]
    check_signal(refs, margin=margin)
    h, w = refs[0].shape
    bc = find_beam_center(refs)
    pitch = float(calibration.pixel_pitch_mm)
    rp = min(r_max, 20 * bin_mm + spot_extent_mm(calibration, pitch) * 3) / pitch + 2
    box = (
        max(0, int(math.floor(bc.y - rp))), min(h, int(math.ceil(bc.y + rp)) + 1),
        max(0, int(math.floor(bc.x - rp))), min(w, int(math.ceil(bc.x + rp)) + 1),
    )
    if flat is not None and sample_box is not None:
        box = sample_box
    mos: Mosaic = merge(refs, box, channels=chans, margin=margin, flat=flat)
    profs = radial_profiles(
        mos, center_xy=(bc.x, bc.y), pixel_pitch_mm=pitch, bin_mm=bin_mm,
        r_max_mm=min(r_max, rp * pitch - pitch), channels=tuple(CH_INDEX[c] for c in chans),
    )
    if calibration.gain_e_per_dn and calibration.read_noise_dn is not None:
        add_spot_noise_model(profs, mos, (bc.x, bc.y), pitch, bin_mm, spot_extent_mm(calibration, pitch),
                             float(calibration.gain_e_per_dn), float(calibration.read_noise_dn))
    return profs
