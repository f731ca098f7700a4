"""extract_frame_set: frames → per-channel non-parametric phase functions (docs/physics.md §3–4).

The sequence of steps; each step lives in its own module: the front end shared with the
screen-response calibration (:mod:`.frontend`), one channel's estimate and correction
(:mod:`.channel`, :mod:`.estimate`, :mod:`.ms`), the absolute scale (:mod:`.normalisation`).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from phasecat.schemas import (
    ChannelCoefficients,
    ExtractionOptions,
    ExtractionResult,
    Provenance,
    QualityFlag,
    RigCalibration,
    canonical_sha256,
)

from . import quality
from .channel import ChannelRun, ChannelSetup, coefficient, run_channel
from .coverage import output_grid
from .estimate import channel_outcome
from .frames import FrameInput, decode
from .frontend import (
    CH_INDEX,
    FrontEnd,
    add_center_error,
    add_spot_noise_model,
    core_radius,
    front_end,
    reference_profiles,
    screen_response,
)
from .geometry import ScreenGeometry
from .ms import RoundCallback
from .normalisation import (
    SPOT_INNER_FRACTION,
    beam_normalisation,
    guard_normalisation,
    joint_spot_powers,
)
from .spot import channel_levels
from .version import ALGORITHM_VERSION

__all__ = ["ALGORITHM_VERSION", "extract_frame_set"]


def extract_frame_set(
    frames: Sequence[FrameInput],
    *,
    calibration: RigCalibration,
    options: ExtractionOptions | None = None,
    coefficients: Mapping[Any, ChannelCoefficients] | None = None,
    dark: FrameInput | None = None,
    flat: FrameInput | None = None,
    reference: FrameInput | Sequence[FrameInput] | None = None,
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
        reference: optional clear-water frame of the same rig (same gain), or a bracket of them (a
            list): σt and σs from it.
        exposure_times_s: per frame, when the files do not carry them.
        truth: only used by plots/benchmarks (ignored here).
        progress: tqdm progress bars (on stderr) for brackets and for the rounds of the
            multiple-scattering correction.
        ms_progress: called after every round of the multiple-scattering correction with its
            :class:`~phasecat.pipelines.extract.ms.rounds.MsRound` (channel, round k, relative change,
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
    reference: FrameInput | Sequence[FrameInput] | None,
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
    margin = float(opts.saturation_margin_dn)
    rule = opts.regularisation_rule

    # 1. decode every input once
    t0 = time.perf_counter()
    decoded = decode(frames, channels=chans, exposure_times_s=exposure_times_s, progress=progress)
    dark_f = decode([dark], channels=chans, role="dark frame")[0] if dark is not None else None
    flat_f = decode([flat], channels=chans, role="flat field")[0] if flat is not None else None
    refs: list[Any] = list(reference) if isinstance(reference, (list, tuple)) else [reference]
    ref_f = decode(refs, channels=chans, role="reference frame") if reference is not None else None
    timings["decode"] = time.perf_counter() - t0

    # 2. the front end: centre, region, mosaic, radial profiles, the spot (and the beam radius used)
    fe = front_end(decoded, calibration, channels=chans, margin=margin, dark=dark_f, flat=flat_f,
                   roi_radius_mm=opts.roi_radius_mm, radial_bin_mm=opts.radial_bin_mm, timings=timings)
    h, w = decoded[0].shape
    flags: list[QualityFlag] = _spot_flags(fe)
    # 3. the extraction's own noise terms: shot and read noise in the spot, the centre's error
    flags += _add_profile_noise(fe, (w, h))
    ref_profiles = None
    if ref_f is not None:
        ref_profiles = reference_profiles(ref_f, fe.calibration, chans, margin, fe.bin_mm, fe.r_max_mm, flat=flat_f,
                                          sample_box=fe.box)
    flags += _center_flags(fe)

    # 4. per channel: estimate, coefficients from the reference, multiple-scattering correction
    response = screen_response(calibration)
    setup = ChannelSetup(
        opts=opts, calibration=fe.calibration,
        channel_fn=channel_outcome if response is None else functools.partial(channel_outcome, screen_response=response),
        theta_out=output_grid(opts.n_theta), rule=rule, depth_mm=L,
        r_core_min=core_radius(fe, opts.beam_core_radius_mm), r_max=fe.r_max_mm, spot_mm=fe.spot_mm,
        progress=progress, ms_progress=ms_progress,
    )
    runs = [
        run_channel(setup, ch, fe.profiles[CH_INDEX[ch]], coefficient(coefficients, ch),
                    None if ref_profiles is None else ref_profiles[CH_INDEX[ch]])
        for ch in chans
    ]
    # 5. the absolute scale (beam or sphere) and the quality flags of every channel
    flags += _normalise_channels(runs, fe, opts, coefficients, chans, L)
    timings["inversion"] = sum(r.t_inv for r in runs)
    t_ms = sum(r.t_ms for r in runs)
    if t_ms:
        timings["ms_correction"] = t_ms
    timings["total"] = time.perf_counter() - t_start
    return _result(runs, fe, opts, calibration, flags, timings)


def _spot_flags(fe: FrontEnd) -> list[QualityFlag]:
    """What the result says about the beam radius: measured instead of the rig's, or unknowable."""
    spot, a_cal, pitch = fe.spot, fe.beam_radius_rig_mm, fe.pitch_mm
    flags: list[QualityFlag] = []
    if fe.radius_measured and spot.radius_mm is not None:
        flags.append(QualityFlag(
            code="beam_radius_measured", severity="info" if a_cal == 0 else "warning",
            message=f"the unscattered spot has a radius of {spot.radius_mm:.3g} mm (second moment, "
            f"{spot.samples} samples); "
            + ("no beam radius was given" if a_cal == 0 else f"the calibration says {a_cal:.3g} mm")
            + "; used the measured radius",
        ))
    elif spot.radius_mm is None and a_cal == 0:
        sat_to = max((float(p.edges_mm[1:][np.nonzero(p.saturated > 0)[0][-1]]) for p in fe.profiles.values()
                      if np.any(p.saturated > 0)), default=0.0)
        if sat_to > 2.0 * pitch:
            flags.append(QualityFlag(
                code="beam_radius_unknown", severity="warning",
                message=f"calibration.beam_radius_mm is 0 but the spot is saturated out to r = {sat_to:.3g} mm "
                "in every exposure, so its radius cannot be measured: the kernel leaves out the beam's "
                "width (small angles biased); set beam_radius_mm or add a shorter exposure",
            ))
    return flags


def _add_profile_noise(fe: FrontEnd, size: tuple[int, int]) -> list[QualityFlag]:
    """The modelled shot and read noise of the spot bins (for the spot powers), and every bin's
    standard error widened by the centre's uncertainty.  Without a gain in the calibration, the gain is
    estimated from the halo next to the spot (:mod:`.noise`) and said so."""
    from .noise import GAIN_RING_GAP_MM, GAIN_RING_MM, estimate_gain

    cal, pitch = fe.calibration, fe.pitch_mm
    flags: list[QualityFlag] = []
    gain, read = cal.gain_e_per_dn, cal.read_noise_dn
    if not gain:
        r_lo = fe.spot_mm + GAIN_RING_GAP_MM
        est = estimate_gain(fe.mosaic, center=fe.center, pitch_mm=pitch, bin_mm=fe.bin_mm, r_lo_mm=r_lo,
                            r_hi_mm=r_lo + GAIN_RING_MM, channels=tuple(fe.profiles))
        if est is not None:
            gain = est.e_per_dn
            flags.append(QualityFlag(
                code="gain_estimated", severity="info",
                message=f"no gain_e_per_dn in the calibration: {gain:.3g} e⁻/DN estimated from the shot noise of "
                f"{est.annuli} annuli next to the spot (spread ±{100 * est.rel_spread:.0f} %); the spot power's σ "
                "uses it",
            ))
    if gain:
        add_spot_noise_model(fe.profiles, fe.mosaic, fe.center, pitch, fe.bin_mm, fe.spot_mm,
                             float(gain), float(read or 0.0))
    if fe.center_std_px > 0:
        for prof in fe.profiles.values():
            add_center_error(prof, fe.center, fe.center_std_px * pitch, size, pitch)
    return flags


def _center_flags(fe: FrontEnd) -> list[QualityFlag]:
    center_std, pitch, bin_mm = fe.center_std_px, fe.pitch_mm, fe.bin_mm
    if center_std * pitch > max(0.5 * bin_mm, 0.25 * fe.spot_mm):
        return [
            QualityFlag(
                code="beam_center_uncertain", severity="warning",
                message=f"beam centre uncertain by {center_std:.2f} px ({center_std * pitch:.3g} mm), "
                f"more than half a radial bin ({bin_mm:.3g} mm)",
            )
        ]
    return []


def _normalise_channels(
    runs: list[ChannelRun], fe: FrontEnd, opts: ExtractionOptions,
    coefficients: Mapping[Any, ChannelCoefficients] | None, chans: list[str], L: float,
) -> list[QualityFlag]:
    """Beam normalisation, quality flags and the ∫p dω = 1 guard of every channel; returns their flags."""
    calibration, spot_mm = fe.calibration, fe.spot_mm
    # the spot powers of all channels together (they share one spot shape), then the beam scale
    ch_idx = tuple(CH_INDEX[c] for c in chans)
    levels = channel_levels(fe.mosaic, ch_idx, center_xy=fe.center, pixel_pitch_mm=fe.pitch_mm,
                            inner_mm=SPOT_INNER_FRACTION * float(calibration.beam_radius_mm))
    spot_powers = joint_spot_powers(
        [(r.ch, r.outcome, r.prof, r.coef) for r in runs], levels, spot_mm=spot_mm, depth_mm=L,
        calibration=calibration,
    )
    flags: list[QualityFlag] = []
    for run in runs:
        ch, outcome = run.ch, run.outcome
        beam_normalisation(
            outcome, run.prof, run.coef, spot_mm=spot_mm, depth_mm=L, calibration=calibration,
            # coefficients measured from a reference frame already rest on the sphere normalisation
            # (σs = ∫x dω / P_ref): using them for the beam scale would be circular, so only report it
            mode=opts.normalisation or ("auto" if coefficient(coefficients, ch) else "sphere"),
            spot=spot_powers.get(ch),
        )
        outcome.flags += quality.channel_flags(
            ch, outcome.diagnostics, run.sel, coef=run.coef, depth_mm=L, ms=run.ms_report, spot_mm=spot_mm,
            scale_rel_std=outcome.scale_rel_std,
        )
        guard_normalisation(outcome)
        flags += outcome.flags
    return flags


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


def _result(
    runs: list[ChannelRun], fe: FrontEnd, opts: ExtractionOptions, rig_calibration: RigCalibration,
    flags: list[QualityFlag], timings: dict[str, float],
) -> ExtractionResult:
    """The result with its provenance; it records the rig's own calibration (not the measured beam radius)."""
    # the level's own σ travels with each table: a combination of rigs fits each rig's level against it
    tables = [r.outcome.table.model_copy(update={"level_rel_sigma": float(r.outcome.scale_rel_std)}) for r in runs]
    diags = [r.outcome.diagnostics for r in runs]
    cal_notes, cal_flags = _calibration_notes(
        fe.calibration, fe.geom, fe.pitch_mm, max((d.theta_max for d in diags), default=0.0))
    flags = flags + cal_flags
    return ExtractionResult(
        method=opts.method,
        channels=tables,
        diagnostics=diags,
        quality_flags=flags,
        beam_center_px=(float(fe.center[0]), float(fe.center[1])),
        beam_center_std_px=float(fe.center_std_px),
        calibration=rig_calibration,
        algorithm_version=ALGORITHM_VERSION,
        timings_s={k: float(v) for k, v in timings.items()},
        provenance=Provenance(
            source="extraction", algorithm_version=ALGORITHM_VERSION, method=opts.method.value,
            parameters=opts.model_dump(mode="json"), rig_id=rig_calibration.rig_id,
            calibration_sha256=canonical_sha256(rig_calibration.model_dump(mode="json")), notes=cal_notes,
        ),
    )
