"""extract_frame_set: frames → per-channel non-parametric phase functions (docs/physics.md §3–4)."""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from phasecat.schemas import (
    Channel,
    ChannelCoefficients,
    ChannelDiagnostics,
    EstimatorMethod,
    ExtractionOptions,
    ExtractionResult,
    MsCorrection,
    MsCorrectionReport,
    PhaseFunctionTable,
    Provenance,
    QualityFlag,
    RigCalibration,
    canonical_sha256,
)
from phasecat.schemas.phase import NORMALIZATION_RTOL, sphere_integral

from . import quality
from .binning import RadialProfile, radial_profiles
from .center import find_beam_center
from .coverage import (
    Filled,
    fill_and_normalise,
    g_uncertainty,
    mean_cosine,
    measured_share,
    output_grid,
    sphere_weights,
)
from .estimators import (
    Estimate,
    derivative_estimate,
    inverse_estimate,
    kernel_for_bins,
    node_grid,
    reference_shape,
)
from .frames import FrameInput, Mosaic, check_signal, decode, merge
from .geometry import ScreenGeometry, screen_geometry
from .kernel import annulus_kernel
from .ms_fit import RoundCallback, tqdm_rounds
from .spot import channel_levels, correct_lattice_sampling, measure_spot

ALGORITHM_VERSION = "extract-1.2.1"

_CH_INDEX = {"R": 0, "G": 1, "B": 2}

#: Relative difference between the calibrated and the measured beam radius above which the measured
#: one is used (the second moment of a sampled disc is good to a few per cent).
BEAM_RADIUS_TOLERANCE = 0.15

#: Spot levels come from the samples within this fraction of the beam radius (a measured radius is
#: good to a few per cent; a pixel half outside the disc would bias its channel's level).
SPOT_INNER_FRACTION = 0.95

#: Smallest factor by which the beam normalisation may rescale the fill of the unmeasured range.
MIN_FILL_SCALE = 0.05

#: Fewest samples a bin needs to give a usable variance.
MIN_BIN_COUNT = 12


@dataclass
class Selection:
    """The bins of one channel that enter the estimate."""

    lo: np.ndarray
    hi: np.ndarray
    r: np.ndarray
    y: np.ndarray
    se: np.ndarray
    index: np.ndarray
    r_core: float
    halo_saturated_to: float


@dataclass
class ChannelOutcome:
    table: PhaseFunctionTable
    diagnostics: ChannelDiagnostics
    flags: list[QualityFlag] = field(default_factory=list)
    estimate: Estimate | None = None
    selection: Selection | None = None
    raw_scale_norm: float = 1.0  # sphere integral of the raw-scale estimate
    scale_rel_std: float = 0.0  # relative 1σ of that integral


def _coefficient(coefficients: Mapping[Any, ChannelCoefficients] | None, ch: str) -> ChannelCoefficients | None:
    if not coefficients:
        return None
    for k, v in coefficients.items():
        if str(getattr(k, "value", k)) == ch:
            return v
    return None


def _spot_extent_mm(calibration: RigCalibration, pitch: float) -> float:
    # disc edge plus a few pixels of blur (screen, optics, sub-pixel centre error)
    return float(calibration.beam_radius_mm) + 3.0 * pitch


def _screen_response(calibration: RigCalibration) -> Callable[[np.ndarray], np.ndarray] | None:
    """T(θ) of the rig's screen (None: T = 1)."""
    from phasecat.pipelines.calibration.response import response_function

    return response_function(calibration.screen_response)


def _calibration_notes(calibration: RigCalibration, geom: ScreenGeometry | None, pitch: float,
                       theta_max: float) -> tuple[str, list[QualityFlag]]:
    """What the result says about the rig's calibration: mapping or nominal pitch, T(θ) or none."""
    flags: list[QualityFlag] = []
    if geom is not None:
        m = geom.mapping
        geo = (f"sample positions through the calibrated mapping ({m.model}, rms residual "
               f"{m.residual_rms_mm * 1e3:.1f} µm; local pitch {pitch:.4g} mm at the beam)")
    else:
        geo = f"one nominal pixel pitch of {calibration.pixel_pitch_mm:.4g} mm (no geometry calibration)"
    sr = calibration.screen_response
    if sr is None:
        resp = "no screen response: T(θ) = 1"
        flags.append(QualityFlag(code="screen_response_absent", severity="info",
                                 message="the calibration has no screen response: T(θ) = 1 at every angle"))
    else:
        ref = sr.reference.phase if sr.reference is not None else "unknown reference"
        resp = (f"screen response T(θ) over {math.degrees(sr.theta_min):.1f}–{math.degrees(sr.theta_max):.1f}° "
                f"({sr.model}, reference {ref})")
        if theta_max > sr.theta_max + 1e-9:
            flags.append(QualityFlag(
                code="screen_response_extrapolated", severity="warning",
                message=f"the measured range reaches {math.degrees(theta_max):.1f}° but the screen response is "
                f"calibrated to {math.degrees(sr.theta_max):.1f}°: beyond, T is its fit's continuation "
                f"(to {math.degrees(sr.theta[-1]):.1f}°, then held)",
            ))
    return f"{geo}; {resp}", flags


def select_bins(
    prof: RadialProfile,
    *,
    r_core_min: float,
    r_max: float,
    spot_mm: float,
) -> Selection:
    """Usable bins: outside the core, inside r_max, enough samples, beyond every saturated bin."""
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


def _spot_noise_model(
    profiles: dict[int, RadialProfile], mosaic: Mosaic, center: tuple[float, float], pitch: float, bin_mm: float,
    spot_mm: float, e_per_dn: float, read_dn: float,
) -> None:
    """Per spot bin, Σ of the samples' modelled variances (DN/s)²: (x·Σt/gain + n·σ_read²)/(Σt)²."""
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


def _add_center_error(
    prof: RadialProfile, center: tuple[float, float], std_mm: float, size: tuple[int, int], pitch: float
) -> None:
    """Widen each bin's standard error by what a centre error does to it: an annulus that the frame
    covers only in part is biased to first order, slope·δ·A, with A the length of the mean unit vector
    of its covered arc (0 for a full circle, 1 for a sliver)."""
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


def _interp_matrix(x_from: np.ndarray, x_to: np.ndarray) -> np.ndarray:
    """M with f(x_to) = M @ f(x_from) for linear interpolation (x_to within the range)."""
    M = np.zeros((x_to.size, x_from.size))
    j = np.clip(np.searchsorted(x_from, x_to) - 1, 0, x_from.size - 2)
    f = np.clip((x_to - x_from[j]) / (x_from[j + 1] - x_from[j]), 0.0, 1.0)
    M[np.arange(x_to.size), j] = 1.0 - f
    M[np.arange(x_to.size), j + 1] = f
    return M


def estimate_channel(
    sel: Selection,
    *,
    method: EstimatorMethod,
    depth_mm: float,
    sigma_t: float,
    beam_radius_mm: float,
    theta_out: np.ndarray,
    rule: str = "evidence",
    ms_profile: np.ndarray | None = None,
    ms_stderr: np.ndarray | None = None,
    reference: np.ndarray | None = None,
    kernel: np.ndarray | None = None,
    previous: Estimate | None = None,
    screen_response: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[Estimate, np.ndarray, np.ndarray, np.ndarray]:
    """Run one estimator on selected bins; map it onto ``theta_out``.

    ``screen_response`` T(θ): the screen's angular response, in the forward model of every estimator
    (the derivative estimators see p·T at the bin's angle; the inverse's kernel columns carry T at
    their nodes — exact to T″·Δθ²/8, under 1e-4 for a smooth T on the node grid).

    Returns (estimate, values_out, cov_or_var_out, measured_out) in the raw (profile) scale.
    """
    y = sel.y if ms_profile is None else sel.y - ms_profile
    se = sel.se if ms_stderr is None else np.sqrt(sel.se**2 + ms_stderr**2)
    th_min = math.atan2(float(sel.lo[0]), depth_mm)
    th_max = math.atan2(float(sel.hi[-1]), depth_mm)
    measured = (theta_out >= th_min - 1e-12) & (theta_out <= th_max + 1e-12)
    if method in (EstimatorMethod.PAPER, EstimatorMethod.EXACT):
        est = derivative_estimate(sel.r, y, se, depth_mm=depth_mm, kind=method.value)
        if screen_response is not None:
            tr = np.maximum(np.asarray(screen_response(est.theta), float), 1e-6)
            est.values, est.sigma = est.values / tr, est.sigma / tr
        # beam-angle grid → output grid (linear), variance interpolated
        order = np.argsort(est.theta)
        t, v, s = est.theta[order], est.values[order], est.sigma[order]
        tm = theta_out[measured]
        vals = np.interp(tm, t, v)
        var = np.interp(tm, t, s**2)
        out = np.zeros_like(theta_out)
        out[measured] = vals
        cov = np.diag(np.where(measured, 0.0, 0.0))
        cov[np.ix_(measured, measured)] = np.diag(var)
        return est, out, cov, measured
    fine = output_grid(max(theta_out.size, 181))
    nodes = node_grid(th_min, np.union1d(fine, theta_out[(theta_out > th_min) & (theta_out < math.pi / 2)]))
    if reference is None:
        rough = derivative_estimate(sel.r, y, se, depth_mm=depth_mm, kind="exact", half_window=5)
        reference = reference_shape(nodes, rough, th_max)
    K = kernel if kernel is not None else kernel_for_bins(
        sel.lo, sel.hi, nodes, depth_mm=depth_mm, sigma_t=sigma_t, beam_radius_mm=beam_radius_mm
    )
    if screen_response is not None and kernel is None:
        K = K * np.asarray(screen_response(nodes), float)[None, :]
    if previous is None or previous.reference is None or previous.theta.size != nodes.size:
        est = inverse_estimate(
            sel.lo, sel.hi, y, se, nodes=nodes, depth_mm=depth_mm, sigma_t=sigma_t,
            beam_radius_mm=beam_radius_mm, reference=reference, rule=rule, kernel=K,
        )
        lam_hint = None
    else:
        est, lam_hint = previous, previous.regularisation
    # second pass: the prior's reference shape refitted to the first solution, so that the
    # smoothness prior does not pull towards the rough estimate's shape
    ref2 = reference_shape(nodes, est, th_max, adapt=True)
    est = inverse_estimate(
        sel.lo, sel.hi, y, se, nodes=nodes, depth_mm=depth_mm, sigma_t=sigma_t,
        beam_radius_mm=beam_radius_mm, reference=ref2, rule=rule, kernel=K, lam_hint=lam_hint,
    )
    tm = theta_out[measured]
    M = _interp_matrix(nodes, tm)
    out = np.zeros_like(theta_out)
    out[measured] = M @ est.values
    cov = np.zeros((theta_out.size, theta_out.size))
    assert est.cov is not None
    cov[np.ix_(measured, measured)] = M @ est.cov @ M.T
    return est, out, cov, measured


def normalise(
    theta_out: np.ndarray, raw: np.ndarray, cov: np.ndarray, measured: np.ndarray
) -> tuple[Filled, np.ndarray, np.ndarray, float]:
    """Fill, normalise over the sphere and propagate the uncertainty (statistics + scale).

    Returns (filled, p, sigma, relative scale std).
    """
    sig_raw = np.sqrt(np.maximum(np.diag(cov), 0.0))
    filled = fill_and_normalise(theta_out, raw, sig_raw, measured)
    N = filled.norm
    w = sphere_weights(theta_out) * measured
    var_stat_N = float(w @ cov @ w)
    rel_N = math.sqrt(var_stat_N + filled.norm_model_std**2) / N
    p = filled.values / N
    sig = np.zeros_like(p)
    sig[measured] = np.sqrt((sig_raw[measured] / N) ** 2 + (p[measured] * rel_N) ** 2)
    # extrapolated samples: the spread of the alternative fill, at least 10 %
    um = ~measured
    alt = filled.alternative / N
    sig[um] = np.maximum(np.abs(alt[um] - p[um]), 0.1 * p[um]) + p[um] * rel_N
    return filled, p, sig, rel_N


def extract_frame_set(
    frames: Sequence[FrameInput],
    *,
    calibration: RigCalibration,
    options: ExtractionOptions | None = None,
    coefficients: Mapping[Any, ChannelCoefficients] | None = None,
    dark: FrameInput | None = None,
    flat: FrameInput | None = None,
    reference: FrameInput | None = None,
    exposure_times_s: Sequence[float] | None = None,
    truth: Mapping[Any, Any] | None = None,
    progress: bool = False,
    ms_progress: RoundCallback | None = None,
) -> ExtractionResult:
    """Extract per-channel phase functions from one frame set (an exposure bracket of one capture).

    Args:
        frames: RAW files / bytes / decoded frames / arrays of one capture (a bracket when several).
        calibration: rig geometry: depth L, pixel pitch, screen radius, beam radius (mm).
        options: estimator, channels, multiple-scattering correction, grid sizes.
        coefficients: σt, σs per channel (mm⁻¹) when known.
        dark, flat: optional dark frame and flat field (same sensor size).
        reference: optional clear-water frame of the same rig (same gain): σt and σs from it.
        exposure_times_s: per frame, when the files do not carry them.
        truth: only used by plots/benchmarks (ignored here).
        progress: tqdm progress bars (on stderr) for brackets and for the rounds of the
            multiple-scattering correction.
        ms_progress: called after every round of the multiple-scattering correction with its
            :class:`~phasecat.pipelines.extract.ms_fit.MsRound` (channel, round k, relative change,
            photons); replaces the rounds' tqdm bar.

    Raises:
        ValueError: naming the file and problem for bad input (see docs/architecture.md).
    """
    del truth
    # Small dense solves: one BLAS thread is ~50× faster than a contended pool on a shared 2-vCPU host.
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _extract(
            frames, calibration=calibration, options=options, coefficients=coefficients, dark=dark,
            flat=flat, reference=reference, exposure_times_s=exposure_times_s, progress=progress,
            ms_progress=ms_progress,
        )


def _extract(
    frames: Sequence[FrameInput],
    *,
    calibration: RigCalibration,
    options: ExtractionOptions | None,
    coefficients: Mapping[Any, ChannelCoefficients] | None,
    dark: FrameInput | None,
    flat: FrameInput | None,
    reference: FrameInput | None,
    exposure_times_s: Sequence[float] | None,
    progress: bool,
    ms_progress: RoundCallback | None = None,
) -> ExtractionResult:
    opts = options or ExtractionOptions()
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    if not (calibration.depth_mm > 0 and math.isfinite(calibration.depth_mm)):
        raise ValueError(f"calibration.depth_mm must be positive, got {calibration.depth_mm!r}")
    chans = [c.value for c in opts.channels]
    L = float(calibration.depth_mm)
    pitch = float(calibration.pixel_pitch_mm)
    margin = float(opts.saturation_margin_dn)
    rule = opts.regularisation_rule

    t0 = time.perf_counter()
    decoded = decode(frames, channels=chans, exposure_times_s=exposure_times_s, progress=progress)
    dark_f = decode([dark], channels=chans, role="dark frame")[0] if dark is not None else None
    flat_f = decode([flat], channels=chans, role="flat field")[0] if flat is not None else None
    ref_f = decode([reference], channels=chans, role="reference frame")[0] if reference is not None else None
    timings["decode"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    check_signal(decoded, margin=margin)
    h, w = decoded[0].shape
    # ---- calibrated rig: sample positions through the mapping, the screen's response T(θ) ----
    geom: ScreenGeometry | None = screen_geometry(calibration, (w, h))
    response = _screen_response(calibration)
    channel_fn = _channel if response is None else functools.partial(_channel, screen_response=response)
    if calibration.beam_center_px is not None:
        cx, cy = (float(v) for v in calibration.beam_center_px)
        if not (-0.5 <= cx <= w - 0.5 and -0.5 <= cy <= h - 0.5):
            raise ValueError(f"beam_center_px = ({cx}, {cy}) lies outside the {w}x{h} frame")
        center_std = 0.0
    else:
        bc = find_beam_center(decoded)
        cx, cy, center_std = bc.x, bc.y, bc.std_px
    timings["center"] = time.perf_counter() - t0
    if geom is not None:
        pitch = geom.pitch_at(cx, cy)  # the spot's neighbourhood sees the local pitch

    # region of interest: the screen, the requested radius, and the frame
    far = max(math.hypot(x - cx, y - cy) for x, y in ((0, 0), (w - 1, 0), (0, h - 1), (w - 1, h - 1))) * pitch
    if geom is not None:
        far = geom.far_mm((cx, cy))
    r_max = far
    for lim in (calibration.screen_radius_mm, opts.roi_radius_mm):
        if lim is not None:
            r_max = min(r_max, float(lim))
    bin_mm = float(opts.radial_bin_mm) if opts.radial_bin_mm else max(2.0 * pitch, r_max / 300.0)
    if r_max < 10 * bin_mm:
        raise ValueError(f"region of interest radius {r_max:.3g} mm is under 10 radial bins of {bin_mm:.3g} mm")
    rp = r_max / pitch + 1
    box = (
        max(0, int(math.floor(cy - rp))), min(h, int(math.ceil(cy + rp)) + 1),
        max(0, int(math.floor(cx - rp))), min(w, int(math.ceil(cx + rp)) + 1),
    ) if geom is None else geom.box((cx, cy), r_max)

    t0 = time.perf_counter()
    mosaic = merge(
        decoded, box, channels=chans, margin=margin, dark=dark_f, flat=flat_f,
        read_noise_dn=calibration.read_noise_dn, gain_e_per_dn=calibration.gain_e_per_dn,
    )
    timings["merge"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ch_idx = tuple(_CH_INDEX[c] for c in chans)
    profiles = radial_profiles(
        mosaic, center_xy=(cx, cy), pixel_pitch_mm=pitch, bin_mm=bin_mm, r_max_mm=r_max, channels=ch_idx,
        radius_mm=None if geom is None else geom.radius_mm(box, (cx, cy)),
    )
    timings["binning"] = time.perf_counter() - t0
    # the spot as the frames show it: an unset (0) or wrong beam radius would cut the spot power, let
    # the spot's edge into the halo bins and drop the beam convolution from the kernel
    rig_calibration = calibration
    spot = measure_spot(mosaic, profiles, center_xy=(cx, cy), pixel_pitch_mm=pitch,
                        max_mm=min(max(5.0, 3.0 * _spot_extent_mm(calibration, pitch)), 0.25 * r_max))
    spot_flags: list[QualityFlag] = []
    a_cal = float(calibration.beam_radius_mm)
    if spot.radius_mm is not None and abs(spot.radius_mm - a_cal) > max(BEAM_RADIUS_TOLERANCE * a_cal, pitch):
        calibration = calibration.model_copy(update={"beam_radius_mm": float(spot.radius_mm)})
        spot_flags.append(QualityFlag(
            code="beam_radius_measured", severity="info" if a_cal == 0 else "warning",
            message=f"the unscattered spot has a radius of {spot.radius_mm:.3g} mm (second moment, "
            f"{spot.samples} samples); "
            + ("no beam radius was given" if a_cal == 0 else f"the calibration says {a_cal:.3g} mm")
            + "; used the measured radius",
        ))
    elif spot.radius_mm is None and a_cal == 0:
        sat_to = max((float(p.edges_mm[1:][np.nonzero(p.saturated > 0)[0][-1]]) for p in profiles.values()
                      if np.any(p.saturated > 0)), default=0.0)
        if sat_to > 2.0 * pitch:
            spot_flags.append(QualityFlag(
                code="beam_radius_unknown", severity="warning",
                message=f"calibration.beam_radius_mm is 0 but the spot is saturated out to r = {sat_to:.3g} mm "
                "in every exposure, so its radius cannot be measured: the kernel leaves out the beam's "
                "width (small angles biased); set beam_radius_mm or add a shorter exposure",
            ))
    correct_lattice_sampling(profiles, mosaic, center_xy=(cx, cy), pixel_pitch_mm=pitch,
                             from_mm=max(_spot_extent_mm(calibration, pitch), spot.edge_mm))
    if calibration.gain_e_per_dn and calibration.read_noise_dn is not None:
        _spot_noise_model(profiles, mosaic, (cx, cy), pitch, bin_mm,
                          max(_spot_extent_mm(calibration, pitch), spot.edge_mm),
                          float(calibration.gain_e_per_dn), float(calibration.read_noise_dn))
    if center_std > 0:
        for prof in profiles.values():
            _add_center_error(prof, (cx, cy), center_std * pitch, (w, h), pitch)

    ref_profiles = None
    if ref_f is not None:
        ref_profiles = _reference_profiles(ref_f, calibration, chans, margin, bin_mm, r_max)

    theta_out = output_grid(opts.n_theta)
    spot_mm = max(_spot_extent_mm(calibration, pitch), spot.edge_mm)
    r_core_min = max(float(opts.beam_core_radius_mm or 0.0), spot_mm, 2.0 * bin_mm)
    tables: list[PhaseFunctionTable] = []
    diags: list[ChannelDiagnostics] = []
    flags: list[QualityFlag] = list(spot_flags)
    t_inv = 0.0
    t_ms = 0.0
    done: list[tuple[str, ChannelOutcome, RadialProfile, ChannelCoefficients | None, Selection, Any]] = []
    if center_std * pitch > max(0.5 * bin_mm, 0.25 * spot_mm):
        flags.append(
            QualityFlag(
                code="beam_center_uncertain", severity="warning",
                message=f"beam centre uncertain by {center_std:.2f} px ({center_std * pitch:.3g} mm), "
                f"more than half a radial bin ({bin_mm:.3g} mm)",
            )
        )
    for ch in chans:
        prof = profiles[_CH_INDEX[ch]]
        coef = _coefficient(coefficients, ch)
        est_coef: ChannelCoefficients | None = None
        sigma_t_guess = 0.0
        if ref_profiles is not None:
            raw_ref = _spot_power(ref_profiles[_CH_INDEX[ch]], spot_mm, None)
            raw_smp = _spot_power(prof, spot_mm, None)
            if raw_ref and raw_smp and 0 < raw_smp[0] < raw_ref[0]:
                sigma_t_guess = -math.log(raw_smp[0] / raw_ref[0]) / L
        sel = select_bins(prof, r_core_min=r_core_min, r_max=r_max, spot_mm=spot_mm)
        if sel.y.size < 10:
            raise ValueError(
                f"channel {ch}: only {sel.y.size} usable radial bins between {sel.r_core:.3g} mm and "
                f"{r_max:.3g} mm (saturated halo or too small a region of interest)"
            )
        sigma_t = float(coef.sigma_t) if coef is not None else sigma_t_guess
        t1 = time.perf_counter()
        first_error: ValueError | None = None
        try:
            outcome: ChannelOutcome | None = channel_fn(
                ch, sel, prof, method=opts.method, depth_mm=L, sigma_t=sigma_t,
                beam_radius_mm=float(calibration.beam_radius_mm), theta_out=theta_out, rule=rule,
            )
        except ValueError as exc:
            # a profile dominated by multiple scattering may leave no single-scattering curve at all;
            # the correction can still start from a parametric fit of every order
            if opts.ms_correction == MsCorrection.OFF or coef is None or coef.sigma_s <= 0:
                raise ValueError(f"channel {ch}: {exc} (is the medium optically thick?)") from exc
            outcome, first_error = None, exc
        if ref_profiles is not None and outcome is not None:
            est_coef = _coefficients_from_reference(
                outcome, prof, ref_profiles[_CH_INDEX[ch]], sigma_t_guess=sigma_t, spot_mm=spot_mm,
                depth_mm=L, calibration=calibration,
            )
            if coef is None and est_coef is not None:
                # the attenuation now uses the measured σt; σs follows from the scale of that estimate
                outcome = channel_fn(
                    ch, sel, prof, method=opts.method, depth_mm=L, sigma_t=float(est_coef.sigma_t),
                    beam_radius_mm=float(calibration.beam_radius_mm), theta_out=theta_out, rule=rule,
                )
                est_coef = _coefficients_from_reference(
                    outcome, prof, ref_profiles[_CH_INDEX[ch]], sigma_t_guess=float(est_coef.sigma_t),
                    spot_mm=spot_mm, depth_mm=L, calibration=calibration,
                ) or est_coef
                coef = est_coef
        t_inv += time.perf_counter() - t1
        ms_report = _ms_decision(opts.ms_correction, coef, L, outcome, sel)
        if ms_report is not None and ms_report.applied:
            from .ms import correct_multiple_scattering

            t1 = time.perf_counter()
            start_reason = _unusable_start(outcome)
            max_rounds = opts.ms_max_iterations
            on_round, close_bar = ms_progress, None
            if on_round is None and progress:
                on_round, close_bar = tqdm_rounds(ch, max_rounds)
            try:
                outcome, ms_report = correct_multiple_scattering(
                    None if start_reason else outcome, ch=ch, sel=sel, prof=prof, coef=coef, calibration=calibration,
                    method=opts.method, theta_out=theta_out, rule=rule, channel_fn=channel_fn,
                    seed=opts.ms_seed,
                    photons=opts.ms_photons,
                    max_iterations=max_rounds,
                    max_ratio=math.inf if opts.ms_max_ratio is None else opts.ms_max_ratio,
                    final_photons=opts.ms_final_photons,
                    ms_method=opts.ms_method, progress=on_round,
                )
            finally:
                if close_bar is not None:
                    close_bar()
            t_ms += time.perf_counter() - t1
            if start_reason and ms_report is not None:
                ms_report.reason += f" (the single-scattering estimate was no usable first guess: {start_reason})"
        if outcome is None:
            raise ValueError(f"channel {ch}: {first_error}; the multiple-scattering correction found no curve either")
        if ms_report is None or not ms_report.applied:
            unusable = _unusable_start(outcome)
            if unusable:
                outcome.flags.append(QualityFlag(
                    code="single_scattering_inconsistent", channel=Channel(ch), severity="error",
                    message=f"the curve is no phase function: {unusable}. Multiple scattering (or another "
                    "signal that single scattering cannot explain) swamps the small-angle signal; give σt and "
                    "σs for the multiple-scattering correction, or dilute the medium",
                ))
        outcome.diagnostics.ms_correction = ms_report
        outcome.diagnostics.coefficients_estimated = est_coef
        done.append((ch, outcome, prof, coef, sel, ms_report))
    # the spot powers of all channels together (they share one spot shape), then the beam scale
    levels = channel_levels(mosaic, ch_idx, center_xy=(cx, cy), pixel_pitch_mm=pitch,
                            inner_mm=SPOT_INNER_FRACTION * float(calibration.beam_radius_mm))
    spot_powers = _joint_spot_powers(
        [(ch, o, pr, cf) for ch, o, pr, cf, _, _ in done], levels, spot_mm=spot_mm, depth_mm=L,
        calibration=calibration,
    )
    for ch, outcome, prof, coef, sel, ms_report in done:
        _beam_normalisation(
            outcome, prof, coef, spot_mm=spot_mm, depth_mm=L, calibration=calibration,
            # coefficients measured from a reference frame already rest on the sphere normalisation
            # (σs = ∫x dω / P_ref): using them for the beam scale would be circular, so only report it
            mode=opts.normalisation or ("auto" if _coefficient(coefficients, ch) else "sphere"),
            spot=spot_powers.get(ch),
        )
        outcome.flags += quality.channel_flags(
            ch, outcome.diagnostics, sel, coef=coef, depth_mm=L, ms=ms_report, spot_mm=spot_mm,
            scale_rel_std=outcome.scale_rel_std,
        )
        _guard_normalisation(outcome)
        tables.append(outcome.table)
        diags.append(outcome.diagnostics)
        flags += outcome.flags
    timings["inversion"] = t_inv
    if t_ms:
        timings["ms_correction"] = t_ms
    timings["total"] = time.perf_counter() - t_start
    cal_notes, cal_flags = _calibration_notes(
        calibration, geom, pitch, max((d.theta_max for d in diags), default=0.0))
    flags += cal_flags
    return ExtractionResult(
        method=opts.method,
        channels=tables,
        diagnostics=diags,
        quality_flags=flags,
        beam_center_px=(float(cx), float(cy)),
        beam_center_std_px=float(center_std),
        calibration=rig_calibration,
        algorithm_version=ALGORITHM_VERSION,
        timings_s={k: float(v) for k, v in timings.items()},
        provenance=Provenance(
            source="extraction", algorithm_version=ALGORITHM_VERSION, method=opts.method.value,
            parameters=opts.model_dump(mode="json"), rig_id=rig_calibration.rig_id,
            calibration_sha256=canonical_sha256(rig_calibration.model_dump(mode="json")), notes=cal_notes,
        ),
    )


def _channel(
    ch: str,
    sel: Selection,
    prof: RadialProfile,
    *,
    method: EstimatorMethod,
    depth_mm: float,
    sigma_t: float,
    beam_radius_mm: float,
    theta_out: np.ndarray,
    rule: str,
    ms_profile: np.ndarray | None = None,
    ms_stderr: np.ndarray | None = None,
    previous: Estimate | None = None,
    screen_response: Callable[[np.ndarray], np.ndarray] | None = None,
    kernel: np.ndarray | None = None,
) -> ChannelOutcome:
    est, raw, cov, measured = estimate_channel(
        sel, method=method, depth_mm=depth_mm, sigma_t=sigma_t, beam_radius_mm=beam_radius_mm,
        theta_out=theta_out, rule=rule, ms_profile=ms_profile, ms_stderr=ms_stderr, previous=previous,
        screen_response=screen_response, kernel=kernel,
    )
    if measured.sum() < 4:
        raise ValueError(
            f"channel {ch}: only {int(measured.sum())} output angles fall in the measured range; raise n_theta"
        )
    filled, p, sig, rel_n = normalise(theta_out, raw, cov, measured)
    g = float(np.clip(mean_cosine(theta_out, p), -1.0, 1.0))
    snr = sel.y / np.maximum(sel.se, 1e-300)
    table = PhaseFunctionTable(
        channel=Channel(ch),
        theta=theta_out.tolist(),
        values=np.clip(p, 0.0, None).tolist(),
        sigma=sig.tolist(),
        measured=measured.tolist(),
        g=g,
        fits=[f.to_schema() for f in filled.fits],
        provenance=Provenance(source="extraction", algorithm_version=ALGORITHM_VERSION, method=method.value),
    )
    diag = ChannelDiagnostics(
        channel=Channel(ch),
        theta_min=float(theta_out[measured][0]),
        theta_max=float(theta_out[measured][-1]),
        n_measured=int(measured.sum()),
        snr_median=float(max(np.median(snr), 0.0)),
        regularisation=est.regularisation,
        regularisation_rule=est.rule,
        extrapolation=filled.fit.to_schema() if filled.fit else None,
        normalisation_sphere=float(1.0 / filled.norm),
        chi2_reduced=est.chi2_reduced,
        g_std=g_uncertainty(theta_out, filled, cov),
    )
    _share(table, diag)
    return ChannelOutcome(
        table=table, diagnostics=diag, estimate=est, selection=sel, raw_scale_norm=filled.norm, scale_rel_std=rel_n
    )


#: A single-scattering estimate whose best HG / 2HG fit misses it by more than this rms (in ln p), or
#: that is zero at more than :data:`START_MAX_ZERO_FRACTION` of the measured angles, holds so much
#: multiple scattering that it cannot start the correction; the all-orders HG fit starts it instead.
START_MAX_RMS_LOG = 0.5
START_MAX_ZERO_FRACTION = 0.05


def _unusable_start(outcome: ChannelOutcome | None) -> str | None:
    """Why the uncorrected estimate cannot be the first guess of the ms iteration (None when it can).

    For weakly forward or backward media E_ms is comparable to E1 near the axis, where the single
    scattering enters only through a small derivative of r·Ē: the uncorrected inverse then comes out
    zero at small angles and rising with θ, a curve no phase function resembles."""
    if outcome is None:
        return None
    t = outcome.table
    m = np.asarray(t.measured, bool)
    zero = float(np.mean(t.values_array()[m] <= 0.0))
    rms = min((f.residual_rms_log for f in t.fits), default=math.inf)
    if zero > START_MAX_ZERO_FRACTION:
        return f"zero at {100 * zero:.0f} % of the measured angles"
    if rms > START_MAX_RMS_LOG:
        return f"its best HG/2HG fit misses it by {rms:.2f} rms in ln p"
    return None


def _share(table: PhaseFunctionTable, diag: ChannelDiagnostics) -> None:
    """Mass and part of g over the measured angles, from the (final) normalised table."""
    mass, gm = measured_share(table.theta_array(), np.clip(table.values_array(), 0.0, None),
                              np.asarray(table.measured, bool))
    diag.mass_measured = float(max(mass, 0.0))
    diag.g_measured = float(gm)


def _ms_decision(
    mode: MsCorrection, coef: ChannelCoefficients | None, depth_mm: float, outcome: ChannelOutcome | None,
    sel: Selection,
) -> MsCorrectionReport | None:
    """Whether to run the multiple-scattering correction, and why (or why not)."""
    if mode == MsCorrection.OFF:
        return MsCorrectionReport(applied=False, reason="ms_correction=off")
    if coef is None or coef.sigma_s <= 0:
        if mode == MsCorrection.ON:
            raise ValueError("ms_correction=on needs sigma_t and sigma_s (coefficients or a reference frame)")
        return MsCorrectionReport(applied=False, reason="sigma_t/sigma_s unknown: cannot simulate E_ms")
    tau_s = coef.sigma_s * depth_mm
    # E_ms/E1 from σt·L, the albedo and g (ms.expected_ms_fraction); compare to the per-bin relative
    # noise of the profile
    from .ms import expected_ms_fraction

    est_fraction = expected_ms_fraction(coef, depth_mm, outcome.table.g if outcome is not None else None)
    rel_noise = float(np.median(sel.se / np.maximum(np.abs(sel.y), 1e-300)))
    rel_noise_angle = rel_noise / math.sqrt(max(sel.y.size / 50.0, 1.0))
    if mode == MsCorrection.AUTO and est_fraction < 0.3 * rel_noise_angle:
        return MsCorrectionReport(
            applied=False,
            reason=f"expected E_ms/E1 (from σt·L, albedo, g) {est_fraction:.2g} is below the noise "
            f"({rel_noise_angle:.2g})",
            ms_fraction=est_fraction,
        )
    try:
        from phasecat.pipelines import photon  # noqa: F401
    except ImportError as exc:
        if mode == MsCorrection.ON:
            raise ValueError(f"ms_correction=on but the photon tracer is unavailable: {exc}") from exc
        return MsCorrectionReport(applied=False, reason=f"photon tracer unavailable: {exc}", ms_fraction=est_fraction)
    return MsCorrectionReport(applied=True, reason=f"σs·L = {tau_s:.3g}: E_ms/E1 ≈ {est_fraction:.2g}", ms_fraction=est_fraction)


def _spot_power(prof: RadialProfile, spot_mm: float, halo: np.ndarray | None) -> tuple[float, float] | None:
    """Power of the unscattered spot (profile units × mm²) and its 1σ: Σ (Ē − halo)·area over r < spot."""
    inside = prof.edges_mm[1:] <= spot_mm + 1e-9
    if not inside.any() or prof.saturated[inside].sum() > 0 or np.any(prof.count[inside] == 0):
        return None
    # each sample stands for the same screen area (pitch² / share of its channel): summing samples is
    # exact for a sharp-edged spot, whatever the sub-pixel centre; annulus areas are not
    near = prof.edges_mm[1:] <= 3.0 * spot_mm + 1e-9
    per_sample = float(np.sum(prof.area_mm2[near]) / max(np.sum(prof.count[near]), 1.0))
    area = prof.count[inside] * per_sample
    tot = float(np.sum(prof.mean[inside] * area))
    if prof.model_var_sum is not None:
        # shot + read noise of the summed samples (the bins' scatter also holds the spot's edge)
        var = float(np.sum(prof.model_var_sum[inside])) * per_sample**2
    else:
        var = float(np.sum((prof.stderr[inside] * area) ** 2))
    if halo is not None:
        hsum = float(np.sum(halo[inside] * area))
        tot -= hsum
        var += (0.2 * hsum) ** 2  # the halo under the spot rests on the extrapolated forward peak
    if not tot > 0:
        return None
    return tot, math.sqrt(var)


def _halo_under_spot(
    outcome: ChannelOutcome, prof: RadialProfile, *, sigma_t: float, spot_mm: float, depth_mm: float,
    calibration: RigCalibration,
) -> np.ndarray | None:
    """Model single-scattering halo (profile units) in the bins inside the spot, from the filled estimate."""
    table = outcome.table
    theta = table.theta_array()
    nodes = theta[theta <= math.pi / 2 + 1e-12]
    if nodes[-1] < math.pi / 2:
        nodes = np.append(nodes, math.pi / 2)
    p = np.interp(nodes, theta, table.values_array())
    edges = prof.edges_mm
    n_in = int(np.searchsorted(edges, spot_mm + 1e-9))
    if n_in < 1:
        return None
    K = annulus_kernel(edges[: n_in + 1], nodes, depth_mm=depth_mm, sigma_t=sigma_t,
                       beam_radius_mm=float(calibration.beam_radius_mm),
                       screen_response=_screen_response(calibration))
    halo = np.zeros(prof.mean.size)
    halo[:n_in] = K @ p * outcome.raw_scale_norm
    return halo


def _joint_spot_powers(
    items: Sequence[tuple[str, ChannelOutcome, RadialProfile, ChannelCoefficients | None]],
    levels: Mapping[int, tuple[float, float, int]],
    *,
    spot_mm: float,
    depth_mm: float,
    calibration: RigCalibration,
) -> dict[str, tuple[float, float]]:
    """Spot power (profile units × mm²) and 1σ of every channel from the spot shape of all samples.

    Each channel alone sums its own samples (:func:`_spot_power`); a sparse channel then depends on
    which of its lattice points the spot's edge covers.  All channels see one spot shape, each at its
    own level q_c (mean of the samples well inside the spot, :func:`channel_levels`), so
    T = Σ_c Σ_samples (v − halo)/q_c counts the spot in samples of the full mosaic and
    P_c = q_c·T·(area per sample).  Needs R, G and B (which tile the screen) with their levels;
    otherwise every channel keeps its own sum.
    """
    own: dict[str, tuple[float, float]] = {}
    parts: dict[str, tuple[float, float, float, RadialProfile]] = {}  # S_c, q_c, σ_q, profile
    for ch, outcome, prof, coef in items:
        if coef is None or coef.sigma_s <= 0:
            continue
        halo = _halo_under_spot(outcome, prof, sigma_t=coef.sigma_t, spot_mm=spot_mm, depth_mm=depth_mm,
                                calibration=calibration)
        sp = _spot_power(prof, spot_mm, halo)
        if sp is None:
            continue
        own[ch] = sp
        lev = levels.get(_CH_INDEX[ch])
        if lev is None or halo is None:
            continue
        inside = prof.edges_mm[1:] <= spot_mm + 1e-9
        s_c = float(np.sum((prof.mean[inside] - halo[inside]) * prof.count[inside]))
        q_c = lev[0] - float(halo[0])
        if s_c > 0 and q_c > 0:
            parts[ch] = (s_c, q_c, lev[1], prof)
    if set(parts) != {"R", "G", "B"}:
        return own
    t_sum = sum(s / q for s, q, _, _ in parts.values())
    near_area = [float(np.sum(p.area_mm2[p.edges_mm[1:] <= 3.0 * spot_mm + 1e-9])) for *_, p in parts.values()]
    near_count = sum(float(np.sum(p.count[p.edges_mm[1:] <= 3.0 * spot_mm + 1e-9])) for *_, p in parts.values())
    per_sample = near_area[0] / max(near_count, 1.0)
    # T's noise: each channel's own relative error, weighted by its share of T
    rel_t = math.sqrt(sum(((s / q) / t_sum * own[ch][1] / own[ch][0]) ** 2 for ch, (s, q, _, _) in parts.items()))
    return {
        ch: (q * t_sum * per_sample, q * t_sum * per_sample * math.hypot(sq / q, rel_t))
        for ch, (_, q, sq, _) in parts.items()
    }


def _beam_normalisation(
    outcome: ChannelOutcome,
    prof: RadialProfile,
    coef: ChannelCoefficients | None,
    *,
    spot_mm: float,
    depth_mm: float,
    calibration: RigCalibration,
    mode: str = "auto",
    spot: tuple[float, float] | None = None,
) -> None:
    """Absolute scale from the unscattered spot when a bracket recorded it unsaturated; with ``mode``
    'auto' or 'beam' it replaces the sphere normalisation ('sphere': only reported).  ``spot``: the
    channel's spot power and 1σ when already measured (:func:`_joint_spot_powers`)."""
    if coef is None or coef.sigma_s <= 0:
        return
    sp = spot
    if sp is None:
        halo = _halo_under_spot(outcome, prof, sigma_t=coef.sigma_t, spot_mm=spot_mm, depth_mm=depth_mm,
                                calibration=calibration)
        sp = _spot_power(prof, spot_mm, halo)
    if sp is None:
        return
    kP0 = sp[0] * math.exp(coef.sigma_t * depth_mm)
    beam = 1.0 / (kP0 * coef.sigma_s)
    d = outcome.diagnostics
    d.normalisation_beam = float(beam)
    if not d.normalisation_sphere:
        return
    ratio = beam / d.normalisation_sphere
    d.normalisation_disagreement = float(ratio - 1.0)
    if mode not in ("auto", "beam"):
        return
    # absolute scale from the beam: the measured samples need no extrapolation; the fill of the
    # unmeasured range is rescaled to complete ∫p dω = 1 (when that is physically possible)
    t = outcome.table
    theta = t.theta_array()
    p = t.values_array()
    m = np.asarray(t.measured, bool)
    w = sphere_weights(theta)
    measured_mass = float(np.sum(w[m] * p[m])) * ratio
    unmeasured = float(np.sum(w[~m] * p[~m]))
    fill_scale = (1.0 - measured_mass) / unmeasured if unmeasured > 0 else math.nan
    # the fill is an extrapolation (broad when the data are noisy); only a beam scale that leaves it
    # almost nothing (or more than five times its mass) is implausible
    if not (MIN_FILL_SCALE <= fill_scale <= 5.0):
        outcome.flags.append(
            QualityFlag(
                code="normalisation_disagreement", channel=t.channel, severity="warning",
                message=f"beam normalisation puts {100 * measured_mass:.0f} % of the sphere in the measured "
                "range, which the fill cannot complete; kept the sphere normalisation",
            )
        )
        return
    rel_beam = math.hypot(sp[1] / sp[0], (coef.sigma_s_std or 0.0) / coef.sigma_s,
                          (coef.sigma_t_std or 0.0) * depth_mm)
    sig = np.asarray(t.sigma, float)
    new_p = np.where(m, p * ratio, p * fill_scale)
    # The table's own integral (the schema's quadrature of the interpolant) must agree: where the beam
    # scale and the fill scale differ a lot, the step between them at the range's ends breaks the
    # normalisation of the interpolated curve; keep the sphere scale then, and say so.
    total = sphere_integral(theta, new_p)
    if abs(total - 1.0) > 0.5 * NORMALIZATION_RTOL:
        outcome.flags.append(
            QualityFlag(
                code="normalisation_disagreement", channel=t.channel, severity="warning",
                message=f"the beam scale (×{ratio:.3g} on the measured range) and the fill (×{fill_scale:.3g}) "
                f"leave ∫p dω = {total:.3g}; kept the sphere normalisation",
            )
        )
        return
    # measured: statistics only (the old sigma without its sphere-scale part) plus the beam's scale
    stat = np.sqrt(np.maximum(sig**2 - (p * outcome.scale_rel_std) ** 2, 0.0))
    new_sig = np.where(m, np.hypot(stat * ratio, new_p * rel_beam), sig * fill_scale)
    outcome.table = t.model_copy(update={"values": new_p.tolist(), "sigma": new_sig.tolist(),
                                         "g": float(np.clip(mean_cosine(theta, new_p), -1.0, 1.0))})
    d.regularisation_rule = (d.regularisation_rule or "") + "; normalised by the unscattered beam"
    outcome.scale_rel_std = float(rel_beam)
    _share(outcome.table, d)


def _guard_normalisation(outcome: ChannelOutcome) -> None:
    """The last line of defence of ∫p dω = 1: a curve whose own integral drifted (a non-converged
    multiple-scattering iterate, a rescaled fill) is renormalised and carries an error flag — never a
    result that breaks its schema, never a silently rescaled one."""
    t = outcome.table
    total = sphere_integral(t.theta_array(), t.values_array())
    if not math.isfinite(total) or total <= 0 or abs(total - 1.0) <= 0.5 * NORMALIZATION_RTOL:
        return
    values = t.values_array() / total
    sigma = None if t.sigma is None else (np.asarray(t.sigma, float) / total).tolist()
    outcome.table = t.model_copy(update={"values": values.tolist(), "sigma": sigma,
                                         "g": float(np.clip(mean_cosine(t.theta_array(), values), -1.0, 1.0))})
    outcome.flags.append(QualityFlag(
        code="normalisation_inconsistent", channel=t.channel, severity="error",
        message=f"the estimate integrated to {total:.3g} over the sphere and was rescaled to 1; its level and "
        "the fill outside the measured range are not to be trusted",
    ))


def _reference_profiles(
    ref: Any, calibration: RigCalibration, chans: list[str], margin: float, bin_mm: float, r_max: float
) -> dict[int, RadialProfile]:
    check_signal([ref], margin=margin)
    h, w = ref.shape
    bc = find_beam_center([ref])
    pitch = float(calibration.pixel_pitch_mm)
    rp = min(r_max, 20 * bin_mm + _spot_extent_mm(calibration, pitch) * 3) / pitch + 2
    box = (
        max(0, int(math.floor(bc.y - rp))), min(h, int(math.ceil(bc.y + rp)) + 1),
        max(0, int(math.floor(bc.x - rp))), min(w, int(math.ceil(bc.x + rp)) + 1),
    )
    mos: Mosaic = merge([ref], box, channels=chans, margin=margin)
    profs = radial_profiles(
        mos, center_xy=(bc.x, bc.y), pixel_pitch_mm=pitch, bin_mm=bin_mm,
        r_max_mm=min(r_max, rp * pitch - pitch), channels=tuple(_CH_INDEX[c] for c in chans),
    )
    if calibration.gain_e_per_dn and calibration.read_noise_dn is not None:
        _spot_noise_model(profs, mos, (bc.x, bc.y), pitch, bin_mm, _spot_extent_mm(calibration, pitch),
                          float(calibration.gain_e_per_dn), float(calibration.read_noise_dn))
    return profs


def _coefficients_from_reference(
    outcome: ChannelOutcome,
    prof: RadialProfile,
    ref: RadialProfile,
    *,
    sigma_t_guess: float,
    spot_mm: float,
    depth_mm: float,
    calibration: RigCalibration,
) -> ChannelCoefficients | None:
    """σt from the ratio of the unscattered spot powers (sample / clear water, the sample's halo under
    the spot removed with the estimate), σs from the estimate's scale: ∫x dω = k·P0·σs with k·P0 the
    reference spot power.  Standard deviations from the bins' noise and a 20 % halo-model error."""
    sp_ref = _spot_power(ref, spot_mm, None)
    halo = _halo_under_spot(outcome, prof, sigma_t=sigma_t_guess, spot_mm=spot_mm, depth_mm=depth_mm,
                            calibration=calibration)
    sp = _spot_power(prof, spot_mm, halo)
    if sp_ref is None or sp is None:
        return None
    ratio = sp[0] / sp_ref[0]
    if not (0 < ratio < 1.5):
        return None
    sigma_t = max(-math.log(min(ratio, 1.0)) / depth_mm, 0.0)
    rel_t = math.hypot(sp[1] / sp[0], sp_ref[1] / sp_ref[0])
    sigma_s = outcome.raw_scale_norm / sp_ref[0]
    rel_s = math.hypot(sp_ref[1] / sp_ref[0], outcome.scale_rel_std)
    sigma_s = min(sigma_s, sigma_t)
    return ChannelCoefficients(
        sigma_t=sigma_t, sigma_s=sigma_s, sigma_t_std=rel_t / depth_mm, sigma_s_std=rel_s * sigma_s
    )
