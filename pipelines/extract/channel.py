"""One channel from its profile to its outcome: the bins, the single-scattering estimate, σt and σs
from a clear-water reference, and the multiple-scattering decision and correction."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from phasecat.schemas import (
    Channel,
    ChannelCoefficients,
    ExtractionOptions,
    MsCorrection,
    MsCorrectionReport,
    QualityFlag,
    RigCalibration,
)

from .binning import RadialProfile
from .estimate import ChannelOutcome, unusable_start
from .frontend import Selection, select_bins
from .ms import RoundCallback, correct_multiple_scattering, ms_decision, tqdm_rounds
from .normalisation import coefficients_from_reference, spot_power


@dataclass
class ChannelRun:
    """One channel's outcome with what its normalisation and flags need; times in s."""

    ch: str
    outcome: ChannelOutcome
    prof: RadialProfile
    coef: ChannelCoefficients | None
    sel: Selection
    ms_report: MsCorrectionReport | None
    t_inv: float = 0.0
    t_ms: float = 0.0


@dataclass(frozen=True)
class ChannelSetup:
    """What every channel of one capture shares: the options, the rig (with the beam radius used),
    the estimate's callable, the output grid (rad) and the radii of the front end (mm)."""

    opts: ExtractionOptions
    calibration: RigCalibration
    channel_fn: Callable[..., ChannelOutcome]
    theta_out: np.ndarray
    rule: str
    depth_mm: float
    r_core_min: float
    r_max: float
    spot_mm: float
    progress: bool
    ms_progress: RoundCallback | None


def coefficient(coefficients: Mapping[Any, ChannelCoefficients] | None, ch: str) -> ChannelCoefficients | None:
    """The caller's coefficients of channel ``ch`` (keys: Channel or str), None when not given."""
    if not coefficients:
        return None
    for k, v in coefficients.items():
        if str(getattr(k, "value", k)) == ch:
            return v
    return None


def _sigma_t_from_spots(prof: RadialProfile, ref: RadialProfile | None, spot_mm: float, depth_mm: float) -> float:
    """σt (mm⁻¹) from the raw spot powers of sample and reference (0 without a reference or spot)."""
    if ref is None:
        return 0.0
    raw_ref = spot_power(ref, spot_mm, None)
    raw_smp = spot_power(prof, spot_mm, None)
    if raw_ref and raw_smp and 0 < raw_smp[0] < raw_ref[0]:
        return -math.log(raw_smp[0] / raw_ref[0]) / depth_mm
    return 0.0


def _single_scattering(
    s: ChannelSetup, ch: str, sel: Selection, prof: RadialProfile, coef: ChannelCoefficients | None,
    ref: RadialProfile | None, sigma_t_guess: float,
) -> tuple[ChannelOutcome | None, ValueError | None, ChannelCoefficients | None, ChannelCoefficients | None]:
    """The uncorrected estimate, and coefficients from the reference when there is one.

    Returns (outcome or None, the estimate's error when none came out, the coefficients used, the
    coefficients estimated from the reference)."""
    est_coef: ChannelCoefficients | None = None
    opts, L = s.opts, s.depth_mm
    sigma_t = float(coef.sigma_t) if coef is not None else sigma_t_guess
    first_error: ValueError | None = None
    try:
        outcome: ChannelOutcome | None = s.channel_fn(
            ch, sel, prof, method=opts.method, depth_mm=L, sigma_t=sigma_t,
            beam_radius_mm=float(s.calibration.beam_radius_mm), theta_out=s.theta_out, rule=s.rule,
        )
    except ValueError as exc:
        # a profile dominated by multiple scattering may leave no single-scattering curve at all;
        # the correction can still start from a parametric fit of every order
        if opts.ms_correction == MsCorrection.OFF or coef is None or coef.sigma_s <= 0:
            raise ValueError(f"channel {ch}: {exc} (is the medium optically thick?)") from exc
        outcome, first_error = None, exc
    if ref is not None and outcome is not None:
        est_coef = coefficients_from_reference(
            outcome, prof, ref, sigma_t_guess=sigma_t, spot_mm=s.spot_mm, depth_mm=L, calibration=s.calibration,
        )
        if coef is None and est_coef is not None:
            # the attenuation now uses the measured σt; σs follows from the scale of that estimate
            outcome = s.channel_fn(
                ch, sel, prof, method=opts.method, depth_mm=L, sigma_t=float(est_coef.sigma_t),
                beam_radius_mm=float(s.calibration.beam_radius_mm), theta_out=s.theta_out, rule=s.rule,
            )
            est_coef = coefficients_from_reference(
                outcome, prof, ref, sigma_t_guess=float(est_coef.sigma_t),
                spot_mm=s.spot_mm, depth_mm=L, calibration=s.calibration,
            ) or est_coef
            coef = est_coef
    return outcome, first_error, coef, est_coef


def _predict_uncorrected(s: ChannelSetup, ch: str, prof: RadialProfile, coef: ChannelCoefficients | None,
                         outcome: ChannelOutcome | None, report: MsCorrectionReport) -> MsCorrectionReport:
    """The correction was turned off: its predicted bias goes into σ and a flag (``ms.uncorrected``)."""
    from .ms.uncorrected import account_uncorrected

    try:
        return account_uncorrected(outcome, report, ch=ch, prof=prof, coef=coef, calibration=s.calibration,
                                   seed=s.opts.ms_seed)
    except (ImportError, RuntimeError) as exc:  # no photon tracer here: say so instead of guessing
        if outcome is not None:
            outcome.flags.append(QualityFlag(
                code="ms_uncorrected", channel=Channel(ch), severity="warning",
                message=f"the multiple-scattering correction is off and its bias could not be predicted "
                f"({type(exc).__name__}: {exc}); σ does not include it",
            ))
        return report


def _multiple_scattering(
    s: ChannelSetup, ch: str, sel: Selection, prof: RadialProfile, coef: ChannelCoefficients | None,
    outcome: ChannelOutcome | None,
) -> tuple[ChannelOutcome | None, MsCorrectionReport | None]:
    """The multiple-scattering correction of a channel that needs it (its rounds on a bar or callback)."""
    opts = s.opts
    start_reason = unusable_start(outcome)
    max_rounds = opts.ms_max_iterations
    on_round, close_bar = s.ms_progress, None
    if on_round is None and s.progress:
        on_round, close_bar = tqdm_rounds(ch, max_rounds)
    try:
        outcome, report = correct_multiple_scattering(
            None if start_reason else outcome, ch=ch, sel=sel, prof=prof, coef=coef, calibration=s.calibration,
            method=opts.method, theta_out=s.theta_out, rule=s.rule, channel_fn=s.channel_fn,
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
    if start_reason and report is not None:
        report.reason += f" (the single-scattering estimate was no usable first guess: {start_reason})"
    return outcome, report


def _uncorrected_advice(coef: ChannelCoefficients | None, depth_mm: float, report: MsCorrectionReport | None) -> str:
    """What to do about a curve that single scattering cannot explain, given why no correction ran."""
    if coef is None or not coef.sigma_s > 0:
        return "give σt and σs for the multiple-scattering correction, or dilute the medium"
    why = report.reason if report is not None else "not attempted"
    tau = f"σt = {coef.sigma_t:.4g} mm⁻¹, σs = {coef.sigma_s:.4g} mm⁻¹ given (σs·L = {coef.sigma_s * depth_mm:.3g})"
    if why == "ms_correction=off":
        return f"{tau}, but the multiple-scattering correction is off (ms_correction=off): run it " \
               f"(ms_correction=auto or on), or dilute the medium"
    return f"{tau}, but the multiple-scattering correction did not run ({why}): run it with " \
           f"ms_correction=on, or dilute the medium"


def run_channel(
    s: ChannelSetup, ch: str, prof: RadialProfile, coef: ChannelCoefficients | None, ref: RadialProfile | None,
) -> ChannelRun:
    """Estimate one channel, corrected for multiple scattering when it needs it.

    Parameters
    ----------
    s : ChannelSetup
        What the channels of the capture share.
    ch : str
        Channel name ("R", "G" or "B").
    prof : RadialProfile
        The channel's radial profile.
    coef : ChannelCoefficients or None
        The caller's σt and σs (mm⁻¹), when given.
    ref : RadialProfile or None
        The channel's profile in the clear-water reference frame, when given.

    Returns
    -------
    ChannelRun
        The outcome (diagnostics with the correction's report and any estimated coefficients), the
        coefficients used, the selected bins and the seconds spent.

    Raises
    ------
    ValueError
        When too few bins are usable, or neither the estimate nor the correction gives a curve.
    """
    L = s.depth_mm
    sigma_t_guess = _sigma_t_from_spots(prof, ref, s.spot_mm, L)
    sel = select_bins(prof, r_core_min=s.r_core_min, r_max=s.r_max, spot_mm=s.spot_mm)
    if sel.y.size < 10:
        raise ValueError(
            f"channel {ch}: only {sel.y.size} usable radial bins between {sel.r_core:.3g} mm and "
            f"{s.r_max:.3g} mm (saturated halo or too small a region of interest)"
        )
    t1 = time.perf_counter()
    outcome, first_error, coef, est_coef = _single_scattering(s, ch, sel, prof, coef, ref, sigma_t_guess)
    t_inv = time.perf_counter() - t1
    t_ms = 0.0
    ms_report = ms_decision(s.opts.ms_correction, coef, L, outcome, sel)
    if ms_report is not None and ms_report.applied:
        t1 = time.perf_counter()
        outcome, ms_report = _multiple_scattering(s, ch, sel, prof, coef, outcome)
        t_ms = time.perf_counter() - t1
    if outcome is None:
        raise ValueError(f"channel {ch}: {first_error}; the multiple-scattering correction found no curve either")
    if (ms_report is not None and not ms_report.applied and s.opts.ms_correction == MsCorrection.OFF
            and s.opts.ms_uncorrected_bias == "predict"):
        ms_report = _predict_uncorrected(s, ch, prof, coef, outcome, ms_report)
    if ms_report is None or not ms_report.applied:
        unusable = unusable_start(outcome)
        if unusable:
            outcome.flags.append(QualityFlag(
                code="single_scattering_inconsistent", channel=Channel(ch), severity="error",
                message=f"the curve is no phase function: {unusable}. Multiple scattering (or another "
                f"signal that single scattering cannot explain) swamps the small-angle signal; "
                f"{_uncorrected_advice(coef, L, ms_report)}",
            ))
    outcome.diagnostics.ms_correction = ms_report
    outcome.diagnostics.coefficients_estimated = est_coef
    return ChannelRun(ch, outcome, prof, coef, sel, ms_report, t_inv, t_ms)
