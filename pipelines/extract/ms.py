"""Multiple-scattering correction: estimate p → simulate E_ms with p → subtract → re-estimate.

The photon tracer (``phasecat.pipelines.photon``) gives the screen irradiance of two or
more scattering events per unit beam power on the profile's own annuli; the
estimate's scale (∫x dω = k·P0·σs) converts it to the profile's units.  Every
iteration uses the same seed (common random numbers), so the change between
iterations measures the fixed-point iteration, not Monte Carlo noise; the
tracer's own standard error is added to the noise of every bin.  The
iteration stops when the curve changes by less than ``tolerance`` of its
uncertainty on the measured range, and reports non-convergence (a growing or
non-shrinking change, or the iteration cap) instead of a confident curve.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from phasecat.schemas import ChannelCoefficients, EstimatorMethod, MsCorrectionReport, RigCalibration

from .binning import RadialProfile
from .ms_fit import MsRound, RoundCallback, single_scattering_kernel

#: Stop when max |Δp| / σ over the measured range falls below this.
TOLERANCE_SIGMA = 0.5
#: σs·L from which the iteration starts from a parametric all-orders fit.
THICK_START = 1.5
#: Bins where E_ms exceeds this multiple of the single scattering are dropped from the estimate
#: (infinite by default: cutting the range makes the thick-medium iteration less stable, not more).
MAX_MS_RATIO = math.inf
#: ... and the rms relative change below this.
MAX_REL_CHANGE = 0.01
#: Steps that stop shrinking while all below this rms relative change count as converged (noise floor).
NOISE_FLOOR_REL_CHANGE = MAX_REL_CHANGE
#: After convergence, E_ms is traced once more with this many times the iterations' photons.
FINAL_PHOTON_FACTOR = 4


def expected_ms_fraction(coef: ChannelCoefficients, depth_mm: float, g: float | None) -> float:
    """E_ms/E1 expected from σt·L, the albedo and g (the tracer's own estimate for an HG of that g;
    g = 0.9 when unknown): the orders beyond the first repeat with the chance that a once-scattered
    photon interacts again (``phasecat.pipelines.photon.analytic``)."""
    from phasecat.pipelines.phase import HenyeyGreenstein
    from phasecat.pipelines.photon import Medium, multiple_scattering_ratio

    gg = 0.9 if g is None or not math.isfinite(g) else float(min(max(g, -0.95), 0.995))
    st = float(coef.sigma_t)
    ss = float(min(coef.sigma_s, st))
    if not (st > 0 and ss > 0):
        return 0.0
    return float(multiple_scattering_ratio(Medium("G", st, ss, HenyeyGreenstein(gg)), float(depth_mm)))


def _forward_anchored(theta: np.ndarray, values: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """The first guess for the tracer: multiple scattering contaminates the estimate most at large
    angles (E_ms/E1 grows with r), so beyond the middle of the measured range use the HG fitted to
    its forward half, scaled to meet the data there."""
    from .coverage import fit_models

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


def _single_scattering_range(sel: Any, ms_y: np.ndarray, max_ratio: float) -> tuple[Any, np.ndarray]:
    """The bins from the inside out while E_ms stays below ``max_ratio`` × the single scattering left
    (y − E_ms): beyond, E1 is a small difference of large numbers and no longer a measurement."""
    keep_all = np.ones(sel.y.size, bool)
    if not math.isfinite(max_ratio):
        return sel, keep_all
    e1 = sel.y - ms_y
    ok = (ms_y <= max_ratio * np.maximum(e1, 0.0)) & (e1 > 0)
    bad = np.nonzero(~ok)[0]
    # tolerate isolated noisy bins: cut at the first run of 3 failing bins
    cut = sel.y.size
    for i in bad:
        if i + 2 < sel.y.size and not ok[i + 1] and not ok[i + 2]:
            cut = int(i)
            break
    cut = max(cut, min(10, sel.y.size))
    keep = np.zeros(sel.y.size, bool)
    keep[:cut] = True
    if keep.all():
        return sel, keep
    return replace(sel, lo=sel.lo[keep], hi=sel.hi[keep], r=sel.r[keep], y=sel.y[keep], se=sel.se[keep],
                   index=sel.index[keep]), keep


def _positive_fraction(outcome: Any) -> float:
    t = outcome.table
    return float(np.mean(np.asarray(t.values)[np.asarray(t.measured, bool)] > 0))


def simulate_ms_profile(
    theta: np.ndarray,
    values: np.ndarray,
    *,
    channel: str,
    coef: ChannelCoefficients,
    calibration: RigCalibration,
    edges_mm: np.ndarray,
    photons: int,
    seed: int,
) -> tuple[np.ndarray, np.ndarray]:
    """E_ms per unit beam power (mm⁻²) on the annuli ``edges_mm`` (uniform from 0) for the table p."""
    from phasecat.pipelines.calibration.response import tracer_weights
    from phasecat.pipelines.phase import TabulatedPhase
    from phasecat.pipelines.photon import Beam, Medium, SlabScene, simulate
    from phasecat.pipelines.photon.tally import smooth_radial

    phase = TabulatedPhase(theta, np.clip(values, 0.0, None))
    rho = float(calibration.beam_radius_mm)
    beam = Beam("tophat", rho) if rho > 0 else Beam()
    n_med = float(calibration.n_medium)
    # Tally half as far again past the last annulus: the running mean is one-sided in the last bins,
    # and a falling E_ms would be biased high exactly at the largest measured angles.
    n_bins = int(edges_mm.size - 1)
    extra = max(1, n_bins // 2)
    width = float(edges_mm[-1]) / n_bins
    scene = SlabScene(
        depth_mm=float(calibration.depth_mm),
        media=(Medium(channel=channel, sigma_t=float(coef.sigma_t), sigma_s=float(coef.sigma_s), phase=phase),),
        n_above=1.0 if n_med == 1.0 else 1.0, n_medium=n_med, n_below=n_med,
        beam=beam, r_max_mm=width * (n_bins + extra), bins=n_bins + extra,
        screen_response=tracer_weights(calibration),  # the screen's T at each hit's incidence angle
    )
    out = simulate(scene, photons=int(photons), seed=int(seed), engine="mc")
    ch = out.channels[0]
    e_ms, err = smooth_radial(np.asarray(ch.radial[2], float), np.asarray(ch.radial_stderr[2], float))
    return e_ms[:n_bins], err[:n_bins]


def parametric_start(
    sel: Any,
    *,
    channel: str,
    coef: ChannelCoefficients,
    calibration: RigCalibration,
    edges_mm: np.ndarray,
    theta: np.ndarray,
    photons: int,
    seed: int,
) -> tuple[float, int, np.ndarray, np.ndarray]:
    """Best HG of every scattering order: g minimising χ² of s·(E1(g) + E_ms(g)) against the profile
    (s fitted in closed form).  Returns (g, tracer runs, s·E_ms on the selected bins, its standard error)."""
    from scipy.optimize import minimize_scalar

    from .coverage import hg_pdf

    nodes = np.append(theta[theta < math.pi / 2], math.pi / 2)
    K = single_scattering_kernel(sel, nodes, coef=coef, calibration=calibration)  # × T(θ_node)
    w = 1.0 / np.maximum(sel.se, 1e-300) ** 2
    memo: dict[float, tuple[float, float, np.ndarray, np.ndarray]] = {}

    def chi2(g: float) -> float:
        e_ms, e_se = simulate_ms_profile(theta, hg_pdf(theta, g), channel=channel, coef=coef,
                                         calibration=calibration, edges_mm=edges_mm, photons=photons, seed=seed)
        model = float(coef.sigma_s) * (K @ hg_pdf(nodes, g)) + e_ms[sel.index]
        s = float(np.sum(w * model * sel.y) / np.sum(w * model * model))
        c = float(np.sum(w * (sel.y - s * model) ** 2))
        memo[g] = (c, s, s * e_ms[sel.index], s * e_se[sel.index])
        return c

    # Forward media first (a Brent search over [0, 0.99]); only when the best g sits at that edge, the
    # weakly forward and backward side as well.  One search over the whole (−0.9, 0.99) can settle in
    # the wrong basin for a forward medium (HG 0.7 at σt·L = 2).
    res = minimize_scalar(chi2, bounds=(0.0, 0.99), method="bounded", options={"xatol": 0.005, "maxiter": 14})
    if min(memo, key=lambda k: memo[k][0]) < 0.05:
        res = minimize_scalar(chi2, bounds=(-0.9, 0.05), method="bounded", options={"xatol": 0.005, "maxiter": 12})
    g = min(memo, key=lambda k: memo[k][0])
    _, s_best, ms_y, ms_se = memo[g]
    del res
    _LAST_START_SCALE[0] = s_best
    return g, len(memo), ms_y, ms_se


#: Scale s of the last parametric start (profile units per unit beam power), for the fit's start.
_LAST_START_SCALE = [math.nan]


def _subtracted(
    channel_fn: Callable[..., Any], ch: str, sel: Any, prof: RadialProfile, ms_y: np.ndarray, ms_se: np.ndarray, *,
    coef: ChannelCoefficients, calibration: RigCalibration, method: EstimatorMethod, theta_out: np.ndarray,
    rule: str, max_ratio: float, previous: Any = None,
) -> Any | None:
    """The estimate with ``ms_y`` (± ``ms_se``, per selected bin) subtracted, on the bins where single
    scattering is left (:func:`_single_scattering_range`); None when no curve comes out."""
    sub, keep = _single_scattering_range(sel, ms_y, max_ratio)
    try:
        return channel_fn(
            ch, sub, prof, method=method, depth_mm=float(calibration.depth_mm), sigma_t=float(coef.sigma_t),
            beam_radius_mm=float(calibration.beam_radius_mm), theta_out=theta_out, rule=rule,
            ms_profile=ms_y[keep], ms_stderr=ms_se[keep], previous=previous,
        )
    except ValueError:
        return None


def _final_step(
    current: Any, *, ch: str, sel: Any, prof: RadialProfile, coef: ChannelCoefficients,
    calibration: RigCalibration, method: EstimatorMethod, theta_out: np.ndarray, rule: str,
    channel_fn: Callable[..., Any], edges: np.ndarray, nodes: np.ndarray, K: np.ndarray, photons: int,
    seed: int, max_ratio: float,
) -> Any | None:
    """One full step at the fixed point with a better-sampled E_ms; None when it leaves no curve."""
    table = current.table
    theta = table.theta_array()
    values = table.values_array()
    e_ms, e_ms_se = simulate_ms_profile(
        theta, values, channel=ch, coef=coef, calibration=calibration, edges_mm=edges, photons=photons, seed=seed,
    )
    model = float(coef.sigma_s) * (K @ np.interp(nodes, theta, values)) + e_ms[sel.index]
    wts = 1.0 / np.maximum(sel.se, 1e-300) ** 2
    scale = float(np.sum(wts * model * sel.y) / np.sum(wts * model * model))
    if not (math.isfinite(scale) and scale > 0):
        return None
    ms_y = scale * e_ms[sel.index]
    cand = _subtracted(channel_fn, ch, sel, prof, ms_y, scale * e_ms_se[sel.index], coef=coef,
                       calibration=calibration, method=method, theta_out=theta_out, rule=rule, max_ratio=max_ratio,
                       previous=current.estimate)
    if cand is None:
        return None
    if _positive_fraction(cand) < min(0.9, _positive_fraction(current)) - 0.05:
        return None
    return cand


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
    """Iterate the correction from ``outcome`` (the uncorrected estimate of one channel).

    ``progress``: called after every round (round k, its relative change, the photons spent) with an
    :class:`~phasecat.pipelines.extract.ms_fit.MsRound`.

    ``final_photons`` (default :data:`FINAL_PHOTON_FACTOR` × ``photons``): once converged, E_ms is
    traced once more with that many photons (the first ``photons`` are the iterations' own, the same
    seed) and subtracted in full: at the fixed point a step only moves the estimate by the Monte Carlo
    noise of E_ms, so this last step halves that noise for the price of a few iterations.

    ``ms_method``: "fit" (default: a Gauss–Newton fit of E1 + E_ms, :mod:`.ms_fit`, for the inverse
    estimator) or "fixed_point" (this iteration; the derivative estimators always use it).

    Returns (corrected outcome, report).  ``channel_fn`` re-runs the estimate with ``ms_profile``.
    """
    assert coef is not None and coef.sigma_s > 0
    if ms_method not in ("fit", "fixed_point"):
        raise ValueError(f"ms_method = {ms_method!r} must be 'fit' or 'fixed_point'")
    sel = outcome.selection if outcome is not None else sel
    last = int(sel.index[-1])
    edges = prof.edges_mm[: last + 2]
    L = float(calibration.depth_mm)
    history: list[float] = []
    fractions: list[float] = []
    converged = False
    total_photons = 0
    diverging = False
    failed = False
    ms_y_prev: np.ndarray | None = None
    scale_prev: float | None = None
    theta0 = np.asarray(theta_out, float)
    start_note = ""
    if outcome is None or coef.sigma_s * L >= THICK_START:
        # optically thick: start from the HG that explains every order, not from a single-scattering
        # estimate that holds all of the multiple scattering (or that failed outright)
        g0, n_runs, ms0, ms0_se = parametric_start(
            sel, channel=ch, coef=coef, calibration=calibration, edges_mm=edges, theta=theta0,
            photons=photons, seed=seed,
        )
        start_note = f"; started from the best all-orders HG (g = {g0:.3f})"
        total_photons += n_runs * photons
        outcome = _subtracted(channel_fn, ch, sel, prof, ms0, ms0_se, coef=coef, calibration=calibration,
                              method=method, theta_out=theta_out, rule=rule, max_ratio=max_ratio)
        if outcome is None:
            report = MsCorrectionReport(
                applied=True, reason=f"σs·L = {coef.sigma_s * L:.3g}: even the best all-orders HG (g = {g0:.3f}) "
                "leaves no single-scattering curve", iterations=0, converged=False, photons=total_photons,
            )
            return None, report
        ms_y_prev = ms0
    if ms_method == "fit" and method == EstimatorMethod.INVERSE:
        from .ms_fit import fit_multiple_scattering, parametric_outcome

        if start_note:
            # optically thick: the subtraction above leaves a noisy curve; the fit starts from the
            # all-orders HG itself, on that curve's nodes and measured range
            outcome = parametric_outcome(outcome, g=g0, scale=_LAST_START_SCALE[0] * float(coef.sigma_s))

        n_final = int(final_photons) if final_photons is not None else FINAL_PHOTON_FACTOR * int(photons)
        return fit_multiple_scattering(
            outcome, ch=ch, sel=sel, prof=prof, coef=coef, calibration=calibration, method=method,
            theta_out=theta_out, rule=rule, channel_fn=channel_fn, seed=seed, photons=photons,
            final_photons=n_final, max_iterations=max_iterations, start_note=start_note,
            start_photons=total_photons, progress=progress,
        )
    current = outcome
    p_last_change = outcome.table.values_array()
    best: tuple[float, Any] | None = None

    nodes = np.append(theta0[theta0 < math.pi / 2], math.pi / 2)
    K = single_scattering_kernel(sel, nodes, coef=coef, calibration=calibration)  # × T(θ_node)
    for _it in range(max_iterations):
        table = current.table
        theta = table.theta_array()
        values = table.values_array()
        if _it == 0:
            values = _forward_anchored(theta, values, np.asarray(table.measured, bool))
        e_ms, e_ms_se = simulate_ms_profile(
            theta, values, channel=ch, coef=coef, calibration=calibration, edges_mm=edges,
            photons=photons, seed=seed,
        )
        total_photons += photons
        # profile units per unit beam power: the scale that fits E1(p) + E_ms(p) to the data (robust even
        # when the fill of an early, contaminated estimate puts far too much mass at large angles)
        p_nodes = np.interp(nodes, theta, table.values_array())
        model = float(coef.sigma_s) * (K @ p_nodes) + e_ms[sel.index]
        wts = 1.0 / np.maximum(sel.se, 1e-300) ** 2
        scale_new = float(np.sum(wts * model * sel.y) / np.sum(wts * model * model))
        if not (math.isfinite(scale_new) and scale_new > 0):
            failed = True
            break
        # how well every order together explains the data with the current curve: the curve handed
        # out without convergence is the best of these, never a worse later iterate
        chi2_total = float(np.sum(wts * (sel.y - scale_new * model) ** 2))
        if best is None or chi2_total < best[0]:
            best = (chi2_total, current)
        new = None
        step = relaxation
        for _try in range(4):
            # under-relaxed fixed point: an early estimate still carries multiple scattering in its tails
            # (too much back-scatter in the fill, so too large a scale and too broad an E_ms), and the
            # scale rests on that fill: a full step would overshoot.  Halve the step when it fails.
            scale = scale_new if scale_prev is None else scale_prev * (scale_new / scale_prev) ** step
            target = scale * e_ms[sel.index]
            ms_y = target if ms_y_prev is None else ms_y_prev + step * (target - ms_y_prev)
            if ms_y_prev is None and _try > 0:
                ms_y = target * step / relaxation
            ms_se = scale * e_ms_se[sel.index]
            cand = _subtracted(channel_fn, ch, sel, prof, ms_y, ms_se, coef=coef, calibration=calibration,
                               method=method, theta_out=theta_out, rule=rule, max_ratio=max_ratio,
                               previous=current.estimate if _it > 0 else None)
            if cand is not None and _positive_fraction(cand) >= min(0.9, _positive_fraction(current)) - 0.05:
                new = cand
                break
            step *= 0.5
        if new is None:
            failed = True
            break
        ms_y_prev, scale_prev = ms_y, scale
        m = np.asarray(new.table.measured, bool)
        p_old = current.table.values_array()
        p_last_change = p_old
        # compare in the data's own scale (p·∫x dω): the fill of the unmeasured range may move the
        # normalisation without the measured curve changing, and that is no reason to iterate
        x_new = new.table.values_array() * new.raw_scale_norm
        x_old = p_old * current.raw_scale_norm
        s_new = np.maximum(np.asarray(new.table.sigma, float) * new.raw_scale_norm, 1e-300)
        change_sigma = float(np.max(np.abs(x_new[m] - x_old[m]) / s_new[m]))
        denom = np.maximum(np.maximum(x_new[m], x_old[m]), 1e-12 * float(np.max(x_new[m])) + 1e-300)
        rel = float(np.sqrt(np.mean(((x_new[m] - x_old[m]) / denom) ** 2)))
        history.append(rel)
        if progress is not None:
            progress(MsRound(channel=ch, round=len(history), max_rounds=max_iterations, rel_change=rel,
                             photons=int(photons), photons_total=total_photons))
        fractions.append(float(np.median(ms_y / np.maximum(np.abs(sel.y - ms_y), 1e-300))))
        current = new
        # below the noise, and small in itself (a huge σ must not make any change look small)
        if len(history) >= 2 and change_sigma < tolerance and rel < MAX_REL_CHANGE:
            converged = True
            break
        if len(history) >= 2:
            # a line search on the relaxation: back off when the change grew, speed up while it shrinks
            relaxation = max(0.15, 0.5 * relaxation) if history[-1] > history[-2] else min(0.85, 1.2 * relaxation)
        if len(history) >= 5 and min(history[-3:]) > 0.95 * min(history[:-3]):
            if max(history[-3:]) < NOISE_FLOOR_REL_CHANGE:
                # the steps no longer shrink but stay tiny: the iterates wander by the Monte Carlo noise
                # of E_ms (a new estimate traces new paths), which the final step below reduces
                converged = True
                start_note += f"; changes stalled at the Monte Carlo noise ({100 * max(history[-3:]):.2g} % rms)"
            else:
                diverging = True
            break
    n_final = int(final_photons) if final_photons is not None else FINAL_PHOTON_FACTOR * int(photons)
    if converged and n_final > photons:
        polished = _final_step(
            current, ch=ch, sel=sel, prof=prof, coef=coef, calibration=calibration, method=method,
            theta_out=theta_out, rule=rule, channel_fn=channel_fn, edges=edges, nodes=nodes, K=K,
            photons=n_final, seed=seed, max_ratio=max_ratio,
        )
        if polished is not None:
            current = polished
            total_photons += n_final
            start_note += f"; final E_ms from {n_final} photons"
    reason = f"σs·L = {coef.sigma_s * L:.3g}: E_ms simulated with the current estimate and subtracted{start_note}"
    if failed:
        reason += "; a step left no positive single-scattering signal (E_ms exceeds the data): stopped"
    elif diverging:
        reason += "; the iteration stopped shrinking (fixed point unstable or absent)"
    elif not converged:
        reason += f"; no convergence within {max_iterations} iterations"
    report = MsCorrectionReport(
        applied=True,
        reason=reason,
        iterations=len(history),
        converged=converged,
        ms_fraction=max(fractions[-1], 0.0) if fractions and math.isfinite(fractions[-1]) else None,
        photons=total_photons,
        history=history,
    )
    if not converged:
        if best is not None and best[1] is not current:
            current = best[1]
            report.reason += "; returned the iterate that fits all orders best"
        # do not hand out a confident curve: widen the measured uncertainty by the last change
        t = current.table
        p = t.values_array()
        if history:
            sig = np.sqrt(np.asarray(t.sigma, float) ** 2 + 4.0 * (p - p_last_change) ** 2)
        else:  # no step succeeded: the curve still holds all of the multiple scattering
            sig = np.maximum(np.asarray(t.sigma, float), p)
        current = replace(current, table=t.model_copy(update={"sigma": sig.tolist()}))
    return current, report
