"""The relaxed fixed-point iteration: estimate p → simulate E_ms with p → subtract → re-estimate.

The photon tracer gives the screen irradiance of two or more scattering events per unit beam power
on the profile's own annuli; the scale that fits E1(p) + E_ms(p) to the data converts it to the
profile's units.  Every iteration uses the same seed (common random numbers), so the change between
iterations measures the fixed-point iteration, not Monte Carlo noise; the tracer's own standard
error is added to the noise of every bin.  The iteration stops when the curve changes by less than
``tolerance`` of its uncertainty on the measured range, and reports non-convergence (a growing or
non-shrinking change, or the iteration cap) instead of a confident curve.  The derivative
estimators always use it; the inverse estimator only with ``ms_method`` 'fixed_point'.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from phasecat.schemas import ChannelCoefficients, EstimatorMethod, MsCorrectionReport, RigCalibration

from ..binning import RadialProfile
from .rounds import MsRound, RoundCallback
from .start import ChannelProblem, positive_fraction, subtracted
from .tracer import simulate_ms_profile, single_scattering_kernel

#: Stop when max |Δp| / σ over the measured range falls below this.
TOLERANCE_SIGMA = 0.5
#: ... and the rms relative change below this.
MAX_REL_CHANGE = 0.01
#: Steps that stop shrinking while all below this rms relative change count as converged (noise floor).
NOISE_FLOOR_REL_CHANGE = MAX_REL_CHANGE


@dataclass(frozen=True)
class _Problem(ChannelProblem):
    """One channel's correction: what every step needs and never changes."""

    max_ratio: float

    def subtract(self, ms_y: np.ndarray, ms_se: np.ndarray, previous: Any = None) -> Any | None:
        """The estimate with ``ms_y`` ± ``ms_se`` (profile units) subtracted (:func:`.start.subtracted`)."""
        return subtracted(self.channel_fn, self.ch, self.sel, self.prof, ms_y, ms_se, coef=self.coef,
                          calibration=self.calibration, method=self.method, theta_out=self.theta_out,
                          rule=self.rule, max_ratio=self.max_ratio, previous=previous)


@dataclass
class _State:
    """What one iteration leaves for the next."""

    current: Any
    relaxation: float
    total_photons: int
    ms_y_prev: np.ndarray | None
    note: str
    scale_prev: float | None = None
    p_last_change: np.ndarray | None = None
    best: tuple[float, Any] | None = None
    history: list[float] = field(default_factory=list)
    fractions: list[float] = field(default_factory=list)
    converged: bool = False
    diverging: bool = False
    failed: bool = False


def _forward_anchored(theta: np.ndarray, values: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """The first guess for the tracer: multiple scattering contaminates the estimate most at large
    angles (E_ms/E1 grows with r), so beyond the middle of the measured range use the HG fitted to
    its forward half, scaled to meet the data there."""
    from ..coverage import fit_models

    idx = np.nonzero(measured)[0]
    if idx.size < 12:
        return values
    cut = float(np.sqrt(theta[idx[0]] * theta[idx[-1]]))  # geometric middle
    fwd = idx[theta[idx] <= cut]
    fits = [f for f in fit_models(theta[fwd], values[fwd], 0.02 * np.abs(values[fwd]) + 1e-300) if f.model == "hg"]
    if not fits or values[fwd[-1]] <= 0:
        return values
    model = fits[0].pdf(theta)
    ratio = values[fwd[-1]] / model[fwd[-1]]
    return np.where(theta > theta[fwd[-1]], model * ratio, values)


def _fitted_scale(pb: _Problem, K: np.ndarray, nodes: np.ndarray, table: Any, e_ms: np.ndarray) -> tuple[float, Any]:
    """The scale (profile units per unit beam power) that fits E1(p) + E_ms(p) to the data, and the
    model of the selected bins per unit scale: robust even when the fill of an early, contaminated
    estimate puts far too much mass at large angles."""
    sel = pb.sel
    p_nodes = np.interp(nodes, table.theta_array(), table.values_array())
    model = float(pb.coef.sigma_s) * (K @ p_nodes) + e_ms[sel.index]
    wts = 1.0 / np.maximum(sel.se, 1e-300) ** 2
    return float(np.sum(wts * model * sel.y) / np.sum(wts * model * model)), model


def _relaxed_step(pb: _Problem, st: _State, e_ms: np.ndarray, e_ms_se: np.ndarray, scale_new: float,
                  first: bool) -> tuple[Any, np.ndarray, float] | None:
    """The under-relaxed fixed-point step: (new outcome, subtracted E_ms, its scale); None when four
    ever shorter steps all leave no usable curve."""
    idx = pb.sel.index
    step = st.relaxation
    for _try in range(4):
        # under-relaxed fixed point: an early estimate still carries multiple scattering in its tails
        # (too much back-scatter in the fill, so too large a scale and too broad an E_ms), and the
        # scale rests on that fill: a full step would overshoot.  Halve the step when it fails.
        scale = scale_new if st.scale_prev is None else st.scale_prev * (scale_new / st.scale_prev) ** step
        target = scale * e_ms[idx]
        ms_y = target if st.ms_y_prev is None else st.ms_y_prev + step * (target - st.ms_y_prev)
        if st.ms_y_prev is None and _try > 0:
            ms_y = target * step / st.relaxation
        ms_se = scale * e_ms_se[idx]
        cand = pb.subtract(ms_y, ms_se, previous=st.current.estimate if not first else None)
        if cand is not None and positive_fraction(cand) >= min(0.9, positive_fraction(st.current)) - 0.05:
            return cand, ms_y, scale
        step *= 0.5
    return None


def _change(new: Any, current: Any) -> tuple[float, float]:
    """(max |Δ|/σ, rms relative change) over the measured range, compared in the data's own scale
    (p·∫x dω): the fill of the unmeasured range may move the normalisation without the measured
    curve changing, and that is no reason to iterate."""
    m = np.asarray(new.table.measured, bool)
    x_new = new.table.values_array() * new.raw_scale_norm
    x_old = current.table.values_array() * current.raw_scale_norm
    s_new = np.maximum(np.asarray(new.table.sigma, float) * new.raw_scale_norm, 1e-300)
    change_sigma = float(np.max(np.abs(x_new[m] - x_old[m]) / s_new[m]))
    denom = np.maximum(np.maximum(x_new[m], x_old[m]), 1e-12 * float(np.max(x_new[m])) + 1e-300)
    rel = float(np.sqrt(np.mean(((x_new[m] - x_old[m]) / denom) ** 2)))
    return change_sigma, rel


def _should_stop(st: _State, change_sigma: float, rel: float, tolerance: float) -> bool:
    """Converged, stalled or diverging after the latest step (and the relaxation's line search)."""
    history = st.history
    # below the noise, and small in itself (a huge σ must not make any change look small)
    if len(history) >= 2 and change_sigma < tolerance and rel < MAX_REL_CHANGE:
        st.converged = True
        return True
    if len(history) >= 2:
        # a line search on the relaxation: back off when the change grew, speed up while it shrinks
        st.relaxation = max(0.15, 0.5 * st.relaxation) if history[-1] > history[-2] else min(0.85, 1.2 * st.relaxation)
    if len(history) >= 5 and min(history[-3:]) > 0.95 * min(history[:-3]):
        if max(history[-3:]) < NOISE_FLOOR_REL_CHANGE:
            # the steps no longer shrink but stay tiny: the iterates wander by the Monte Carlo noise
            # of E_ms (a new estimate traces new paths), which the final step reduces
            st.converged = True
            st.note += f"; changes stalled at the Monte Carlo noise ({100 * max(history[-3:]):.2g} % rms)"
        else:
            st.diverging = True
        return True
    return False


def _final_step(pb: _Problem, current: Any, *, edges: np.ndarray, nodes: np.ndarray, K: np.ndarray,
                photons: int, seed: int) -> Any | None:
    """One full step at the fixed point with a better-sampled E_ms; None when it leaves no curve."""
    table = current.table
    theta = table.theta_array()
    values = table.values_array()
    sel = pb.sel
    e_ms, e_ms_se = simulate_ms_profile(
        theta, values, channel=pb.ch, coef=pb.coef, calibration=pb.calibration, edges_mm=edges, photons=photons,
        seed=seed,
    )
    model = float(pb.coef.sigma_s) * (K @ np.interp(nodes, theta, values)) + e_ms[sel.index]
    wts = 1.0 / np.maximum(sel.se, 1e-300) ** 2
    scale = float(np.sum(wts * model * sel.y) / np.sum(wts * model * model))
    if not (math.isfinite(scale) and scale > 0):
        return None
    ms_y = scale * e_ms[sel.index]
    cand = pb.subtract(ms_y, scale * e_ms_se[sel.index], previous=current.estimate)
    if cand is None:
        return None
    if positive_fraction(cand) < min(0.9, positive_fraction(current)) - 0.05:
        return None
    return cand


def _report(st: _State, pb: _Problem, max_iterations: int) -> MsCorrectionReport:
    L = float(pb.calibration.depth_mm)
    reason = f"σs·L = {pb.coef.sigma_s * L:.3g}: E_ms simulated with the current estimate and subtracted{st.note}"
    if st.failed:
        reason += "; a step left no positive single-scattering signal (E_ms exceeds the data): stopped"
    elif st.diverging:
        reason += "; the iteration stopped shrinking (fixed point unstable or absent)"
    elif not st.converged:
        reason += f"; no convergence within {max_iterations} iterations"
    fractions = st.fractions
    return MsCorrectionReport(
        applied=True,
        reason=reason,
        iterations=len(st.history),
        converged=st.converged,
        ms_fraction=max(fractions[-1], 0.0) if fractions and math.isfinite(fractions[-1]) else None,
        photons=st.total_photons,
        history=st.history,
    )


def _unconverged(st: _State, report: MsCorrectionReport) -> Any:
    """The curve handed out without convergence: the iterate that fits all orders best, its measured
    uncertainty widened by the last change (never a confident curve)."""
    current = st.current
    if st.best is not None and st.best[1] is not current:
        current = st.best[1]
        report.reason += "; returned the iterate that fits all orders best"
    t = current.table
    p = t.values_array()
    if st.history:
        sig = np.sqrt(np.asarray(t.sigma, float) ** 2 + 4.0 * (p - st.p_last_change) ** 2)
    else:  # no step succeeded: the curve still holds all of the multiple scattering
        sig = np.maximum(np.asarray(t.sigma, float), p)
    return replace(current, table=t.model_copy(update={"sigma": sig.tolist()}))


def iterate_fixed_point(
    outcome: Any,
    *,
    ch: str,
    sel: Any,
    prof: RadialProfile,
    coef: ChannelCoefficients,
    calibration: RigCalibration,
    method: EstimatorMethod,
    theta_out: np.ndarray,
    rule: str,
    channel_fn: Callable[..., Any],
    edges: np.ndarray,
    seed: int,
    photons: int,
    max_iterations: int,
    tolerance: float,
    relaxation: float,
    max_ratio: float,
    n_final: int,
    progress: RoundCallback | None,
    total_photons: int,
    ms_y_prev: np.ndarray | None,
    start_note: str,
) -> tuple[Any, MsCorrectionReport]:
    """Iterate subtract-and-re-estimate from ``outcome`` until the curve stops changing.

    Parameters
    ----------
    outcome : ChannelOutcome
        The first estimate (uncorrected, or the all-orders start of a thick medium).
    ch, sel, prof, coef, calibration, method, theta_out, rule, channel_fn
        As for :func:`phasecat.pipelines.extract.ms.correct.correct_multiple_scattering`.
    edges : numpy.ndarray
        Annulus edges up to the last selected bin, mm.
    seed, photons : int
        The tracer's seed and photons per iteration.
    max_iterations : int
        Iteration cap.
    tolerance : float
        Converged below this max |Δx|/σ (and 1 % rms).
    relaxation : float
        First under-relaxation of the step (0–1).
    max_ratio : float
        Largest E_ms/E1 of a bin kept in the estimate.
    n_final : int
        Photons of the final, better-sampled step once converged (none when not above ``photons``).
    progress : RoundCallback or None
        Called after every round.
    total_photons : int
        Photons already traced for this channel (the start).
    ms_y_prev : numpy.ndarray or None
        E_ms already subtracted from ``outcome`` (profile units per selected bin), None if none.
    start_note : str
        Text the report's reason carries about the start.

    Returns
    -------
    tuple
        (corrected outcome, report).
    """
    pb = _Problem(ch, sel, prof, coef, calibration, method, theta_out, rule, channel_fn, max_ratio)
    st = _State(current=outcome, relaxation=relaxation, total_photons=total_photons, ms_y_prev=ms_y_prev,
                note=start_note, p_last_change=outcome.table.values_array())
    theta0 = np.asarray(theta_out, float)
    nodes = np.append(theta0[theta0 < math.pi / 2], math.pi / 2)
    K = single_scattering_kernel(sel, nodes, coef=coef, calibration=calibration)  # × T(θ_node)
    for _it in range(max_iterations):
        table = st.current.table
        theta = table.theta_array()
        values = table.values_array()
        if _it == 0:
            values = _forward_anchored(theta, values, np.asarray(table.measured, bool))
        e_ms, e_ms_se = simulate_ms_profile(
            theta, values, channel=ch, coef=coef, calibration=calibration, edges_mm=edges,
            photons=photons, seed=seed,
        )
        st.total_photons += photons
        scale_new, model = _fitted_scale(pb, K, nodes, table, e_ms)
        if not (math.isfinite(scale_new) and scale_new > 0):
            st.failed = True
            break
        # how well every order together explains the data with the current curve: the curve handed
        # out without convergence is the best of these, never a worse later iterate
        wts = 1.0 / np.maximum(sel.se, 1e-300) ** 2
        chi2_total = float(np.sum(wts * (sel.y - scale_new * model) ** 2))
        if st.best is None or chi2_total < st.best[0]:
            st.best = (chi2_total, st.current)
        stepped = _relaxed_step(pb, st, e_ms, e_ms_se, scale_new, first=_it == 0)
        if stepped is None:
            st.failed = True
            break
        new, ms_y, scale = stepped
        st.ms_y_prev, st.scale_prev = ms_y, scale
        st.p_last_change = st.current.table.values_array()
        change_sigma, rel = _change(new, st.current)
        st.history.append(rel)
        if progress is not None:
            progress(MsRound(channel=ch, round=len(st.history), max_rounds=max_iterations, rel_change=rel,
                             photons=int(photons), photons_total=st.total_photons))
        st.fractions.append(float(np.median(ms_y / np.maximum(np.abs(sel.y - ms_y), 1e-300))))
        st.current = new
        if _should_stop(st, change_sigma, rel, tolerance):
            break
    if st.converged and n_final > photons:
        polished = _final_step(pb, st.current, edges=edges, nodes=nodes, K=K, photons=n_final, seed=seed)
        if polished is not None:
            st.current = polished
            st.total_photons += n_final
            st.note += f"; final E_ms from {n_final} photons"
    report = _report(st, pb, max_iterations)
    current = st.current if st.converged else _unconverged(st, report)
    return current, report
