"""The multiple-scattering correction of one channel: its start, then the Gauss–Newton fit
(:mod:`.fit`) or the fixed-point iteration (:mod:`.fixed_point`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from phasecat.schemas import ChannelCoefficients, EstimatorMethod, MsCorrectionReport, RigCalibration

from ..binning import RadialProfile
from . import fit as fit_module
from .fixed_point import TOLERANCE_SIGMA, iterate_fixed_point
from .rounds import RoundCallback
from .start import parametric_start_scaled, subtracted

#: σs·L from which the iteration starts from a parametric all-orders fit.
THICK_START = 1.5
#: Bins where E_ms exceeds this multiple of the single scattering are dropped from the estimate
#: (infinite by default: cutting the range makes the thick-medium iteration less stable, not more).
MAX_MS_RATIO = math.inf
#: After convergence, E_ms is traced once more with this many times the iterations' photons.
FINAL_PHOTON_FACTOR = 4


@dataclass
class _Start:
    """Where the correction starts: the estimate, the E_ms already subtracted from it (profile units per
    selected bin), the photons traced for it, and for a thick medium the all-orders HG (g, scale s)."""

    outcome: Any
    ms_y: np.ndarray | None = None
    photons: int = 0
    note: str = ""
    g: float = math.nan
    scale: float = math.nan


def _thick_start(
    sel: Any, *, ch: str, prof: RadialProfile, coef: ChannelCoefficients, calibration: RigCalibration,
    method: EstimatorMethod, theta_out: np.ndarray, rule: str, channel_fn: Callable[..., Any], edges: np.ndarray,
    theta: np.ndarray, photons: int, seed: int, max_ratio: float,
) -> _Start:
    """Optically thick: start from the HG that explains every order, not from a single-scattering
    estimate that holds all of the multiple scattering (or that failed outright)."""
    g0, n_runs, ms0, ms0_se, s0 = parametric_start_scaled(
        sel, channel=ch, coef=coef, calibration=calibration, edges_mm=edges, theta=theta,
        photons=photons, seed=seed,
    )
    outcome = subtracted(channel_fn, ch, sel, prof, ms0, ms0_se, coef=coef, calibration=calibration,
                         method=method, theta_out=theta_out, rule=rule, max_ratio=max_ratio)
    return _Start(outcome=outcome, ms_y=ms0, photons=n_runs * photons,
                  note=f"; started from the best all-orders HG (g = {g0:.3f})", g=g0, scale=s0)


def correct_multiple_scattering(
    outcome: Any,
    *,
    ch: str,
    sel: Any = None,
    prof: RadialProfile,
    coef: ChannelCoefficients | None,
    calibration: RigCalibration,
    method: EstimatorMethod,
    theta_out: np.ndarray,
    rule: str,
    channel_fn: Callable[..., Any],
    seed: int = 1,
    photons: int = 400_000,
    max_iterations: int = 16,
    tolerance: float = TOLERANCE_SIGMA,
    relaxation: float = 0.7,
    max_ratio: float = MAX_MS_RATIO,
    final_photons: int | None = None,
    ms_method: str = "fit",
    progress: RoundCallback | None = None,
) -> tuple[Any, MsCorrectionReport]:
    """Correct one channel's estimate for multiple scattering.

    Parameters
    ----------
    outcome : ChannelOutcome or None
        The uncorrected estimate of the channel; None when none came out (the all-orders HG start
        then replaces it).
    ch : str
        Channel name.
    sel : Selection, optional
        The selected bins, when ``outcome`` is None (else its own).
    prof : RadialProfile
        The channel's radial profile (annulus edges in mm).
    coef : ChannelCoefficients
        σt and σs, mm⁻¹ (σs > 0).
    calibration : RigCalibration
        The rig: depth, beam radius (mm), screen response.
    method : EstimatorMethod
        The estimator.
    theta_out : numpy.ndarray
        Output θ grid, rad.
    rule : str
        Regularisation weight rule of the inverse estimator.
    channel_fn : callable
        Re-runs the estimate with ``ms_profile`` (and ``kernel`` for the fit).
    seed, photons : int
        The tracer's seed and photons per trace.
    max_iterations : int
        Round cap.
    tolerance : float
        Converged below this max |Δp|/σ (fixed point).
    relaxation : float
        First under-relaxation of the fixed-point step.
    max_ratio : float
        Largest E_ms/E1 of a bin kept in the fixed-point estimate.
    final_photons : int, optional
        Default :data:`FINAL_PHOTON_FACTOR` × ``photons``: once converged, E_ms is traced once more
        with that many photons (the first ``photons`` are the iterations' own, the same seed) and
        subtracted in full: at the fixed point a step only moves the estimate by the Monte Carlo
        noise of E_ms, so this last step halves that noise for the price of a few iterations.
    ms_method : str
        "fit" (default: a Gauss–Newton fit of E1 + E_ms, :mod:`.fit`, for the inverse estimator) or
        "fixed_point" (:mod:`.fixed_point`; the derivative estimators always use it).
    progress : RoundCallback, optional
        Called after every round (round k, its relative change, the photons spent) with an
        :class:`~phasecat.pipelines.extract.ms.rounds.MsRound`.

    Returns
    -------
    tuple
        (corrected outcome — None when even the all-orders start leaves no curve —, report).
    """
    assert coef is not None and coef.sigma_s > 0
    if ms_method not in ("fit", "fixed_point"):
        raise ValueError(f"ms_method = {ms_method!r} must be 'fit' or 'fixed_point'")
    sel = outcome.selection if outcome is not None else sel
    last = int(sel.index[-1])
    edges = prof.edges_mm[: last + 2]
    L = float(calibration.depth_mm)
    theta0 = np.asarray(theta_out, float)
    start = _Start(outcome=outcome)
    if outcome is None or coef.sigma_s * L >= THICK_START:
        start = _thick_start(sel, ch=ch, prof=prof, coef=coef, calibration=calibration, method=method,
                             theta_out=theta_out, rule=rule, channel_fn=channel_fn, edges=edges, theta=theta0,
                             photons=photons, seed=seed, max_ratio=max_ratio)
        if start.outcome is None:
            report = MsCorrectionReport(
                applied=True, reason=f"σs·L = {coef.sigma_s * L:.3g}: even the best all-orders HG (g = {start.g:.3f}) "
                "leaves no single-scattering curve", iterations=0, converged=False, photons=start.photons,
            )
            return None, report
    outcome = start.outcome
    n_final = int(final_photons) if final_photons is not None else FINAL_PHOTON_FACTOR * int(photons)
    if ms_method == "fit" and method == EstimatorMethod.INVERSE:
        if start.note:
            # optically thick: the subtraction above leaves a noisy curve; the fit starts from the
            # all-orders HG itself, on that curve's nodes and measured range
            outcome = fit_module.parametric_outcome(outcome, g=start.g, scale=start.scale * float(coef.sigma_s))
        return fit_module.fit_multiple_scattering(
            outcome, ch=ch, sel=sel, prof=prof, coef=coef, calibration=calibration, method=method,
            theta_out=theta_out, rule=rule, channel_fn=channel_fn, seed=seed, photons=photons,
            final_photons=n_final, max_iterations=max_iterations, start_note=start.note,
            start_photons=start.photons, progress=progress,
        )
    return iterate_fixed_point(
        outcome, ch=ch, sel=sel, prof=prof, coef=coef, calibration=calibration, method=method,
        theta_out=theta_out, rule=rule, channel_fn=channel_fn, edges=edges, seed=seed, photons=photons,
        max_iterations=max_iterations, tolerance=tolerance, relaxation=relaxation, max_ratio=max_ratio,
        n_final=n_final, progress=progress, total_photons=start.photons, ms_y_prev=start.ms_y,
        start_note=start.note,
    )
