"""Multiple-scattering correction as a fit of the whole forward model (Gauss–Newton).

The profile is modelled as

    Ē = K x + M(x),     M(x) = N_x/σs · E_ms(x / N_x),

with x the phase function in the data's units on the inverse estimator's θ nodes (N_x = ∫x dω over
the sphere, the fill of the unmeasured range included), K the exact single-scattering kernel and
E_ms the tracer's screen irradiance of every order ≥ 2 per unit beam power.  M is linearised at
the current x with the Jacobian J from recorded photon paths (:mod:`phasecat.pipelines.photon.paths`),
so one Gauss–Newton step is the existing regularised inverse solve of

    Ē − M(x_k) + J x_k = (K + J) x

under the same smoothness prior and weight rule; the Monte Carlo standard error of M joins every
bin's noise.  A fixed-point iteration (subtract M, re-estimate with K alone) leaves out J: where M
dwarfs K x a small error in x moves M by more than the error, and the iteration amplifies the
tracer's noise instead of converging.  With J the step accounts for how M follows x.

Paths are reused while they stay valid: M and J at a new x are the reweighted path sums (exact at
the traced phase function, unbiased nearby), and a retrace is forced when the effective sample
size of the reweighting falls below :data:`MIN_EFFECTIVE_FRACTION`.  Reused paths are common random
numbers: the change between two such steps is the fit's, not Monte Carlo noise.  The photon budget
follows the precision the step needs (:mod:`.schedule`); convergence is only declared on a step at
the final count that reused the previous paths.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from phasecat.schemas import ChannelCoefficients, MsCorrectionReport, RigCalibration

from ..binning import RadialProfile
from ..coverage import sphere_weights
from ..quality import ms_sampling_flag, sync_measured
from . import schedule as _schedule
from .linearise import Model, linearise, phase_of, smoothing_matrix
from .rounds import MsRound, RoundCallback
from .schedule import more_photons, path_count
from .start import ChannelProblem
from .tracer import path_scene, single_scattering_kernel

#: Retrace when the reweighted paths keep less than this fraction of their effective sample size.
MIN_EFFECTIVE_FRACTION = 0.5
#: The first traces use this fraction of the final photon count.
START_PHOTON_FRACTION = 0.125
#: Converged when max |Δx|/σ over the measured range is below this ...
TOLERANCE_SIGMA = 0.5
#: ... and the rms relative change below this.
MAX_REL_CHANGE = 0.01
#: Steps below this many σ (or 3 × MAX_REL_CHANGE) at a photon count call for more photons.
MORE_PHOTONS_SIGMA = 2.0
#: The measured range ends where the single scattering of a bin falls below this many times the
#: total noise of the bin (data, the model's Monte Carlo noise and MS_MODEL_REL of M), over a
#: sliding window of neighbouring bins.
MIN_SS_SNR = 3.0
#: Relative error of the multiple-scattering model beyond its Monte Carlo noise (the linearisation,
#: the tracer's float32 / table sampling, the unmeasured forward peak), part of every bin's noise.
MS_MODEL_REL = 0.01
#: Fewest bins the measured range keeps.
MIN_BINS = 10
#: The final traces' photon count is the smaller of two sufficient ones: enough for their Monte Carlo
#: noise on the multiple-scattering model to be at most MS_NOISE_RATIO of the bins' own noise (median
#: over bins; 0.3 adds 4.5 % to the variance) — what a thin medium, whose M is a small part of the
#: signal, needs — or enough for TARGET_PATHS paths (photons of order ≥ 2 reaching the screen) for a
#: stable Jacobian — what a dense one needs, its residual M noise being carried in the likelihood and σ.
#: Bounded by the first trace's count and MAX_PHOTON_GROWTH × the requested one (per schedule: .schedule).
MS_NOISE_RATIO = _schedule.LEGACY.noise_ratio
TARGET_PATHS = _schedule.LEGACY.target_paths
MAX_PHOTON_GROWTH = 8
#: A step is rejected when the all-orders χ² at its curve exceeds the accepted one's by more than
#: this many times its noise √(2n) and by more than the accepted χ² itself (more than doubled).
REJECT_CHI2_NOISE = 10.0


@dataclass
class FitState:
    """What one iteration leaves for the next (for the report and the bench)."""

    photons: int = 0
    traces: int = 0
    history: list[float] = field(default_factory=list)
    photon_counts: list[int] = field(default_factory=list)
    rejected: int = 0


def _change(new: Any, old: Any) -> tuple[float, float]:
    """(max |Δ|/σ, rms relative change) over the measured range, in the data's scale."""
    m = np.asarray(new.table.measured, bool) & np.asarray(old.table.measured, bool)
    if m.sum() < 2:
        return math.inf, math.inf
    x_new = new.table.values_array() * new.raw_scale_norm
    x_old = old.table.values_array() * old.raw_scale_norm
    s_new = np.maximum(np.asarray(new.table.sigma, float) * new.raw_scale_norm, 1e-300)
    change_sigma = float(np.max(np.abs(x_new[m] - x_old[m]) / s_new[m]))
    denom = np.maximum(np.maximum(np.abs(x_new[m]), np.abs(x_old[m])), 1e-12 * float(np.max(np.abs(x_new[m]))) + 1e-300)
    rel = float(np.sqrt(np.mean(((x_new[m] - x_old[m]) / denom) ** 2)))
    return change_sigma, rel


def parametric_outcome(template: Any, *, g: float, scale: float) -> Any:
    """An outcome whose curve is a Henyey–Greenstein phase function, on another outcome's nodes.

    Parameters
    ----------
    template : ChannelOutcome
        An estimate's outcome: its nodes, output grid and measured range are kept.
    g : float
        Asymmetry of the HG curve.
    scale : float
        The data scale N_x (profile units × sr⁻¹ per unit ∫p dω).

    Returns
    -------
    ChannelOutcome
        ``template`` with its table's values and its estimate's values (and prior reference) replaced.
    """
    from ..coverage import hg_pdf

    t = template.table
    th = t.theta_array()
    p = hg_pdf(th, g)
    p = p / float(sphere_weights(th) @ p)
    est = template.estimate
    x = scale * hg_pdf(np.asarray(est.theta, float), g) / float(sphere_weights(th) @ hg_pdf(th, g))
    new_est = replace(est, values=x, model=None, reference=np.maximum(x, 1e-300))
    table = t.model_copy(update={"values": p.tolist()})
    return replace(template, table=table, estimate=new_est, raw_scale_norm=float(scale))


def after_inner_ringing(p: np.ndarray, measured: np.ndarray, bad: np.ndarray, *, min_left: int = 30) -> int | None:
    """Index where the measured range restarts when its values ≤ 0 (``bad``) lie at its inner edge.

    The innermost nodes rest on the fewest annuli, next to the spot: an inversion that rings there dips
    to ≤ 0 and overshoots after it.  When the positive run beyond the last dip is longer than the one
    before the first, the range starts one half-period of the ringing past its first crest after the
    dip (the crest lies a half-period from the dip); ``None`` when the dips are not at the inner edge
    or fewer than ``min_left`` samples would stay measured.
    """
    idx = np.nonzero(measured)[0]
    first, last = int(idx[0]), int(idx[-1])
    b = int(bad[-1])
    if last - b <= int(bad[0]) - first:
        return None
    k = b + 1
    while k < last and p[k + 1] > p[k]:
        k += 1
    start = k + (k - b)
    if last - start < min_left:
        return None
    return start


def determined_bins(sel: Any, K: np.ndarray, x: np.ndarray, model: Model, *, window_rel: float = 0.08) -> int:
    """How many bins (from the inside out) the data determine.

    The single scattering K x of a window of neighbouring bins (±``window_rel``·r) stays above
    :data:`MIN_SS_SNR` times the noise of that window (data, Monte Carlo noise of M and the model
    error :data:`MS_MODEL_REL`·M, the latter correlated across the window).  Isolated failing bins are
    tolerated: the cut is at the first of three consecutive ones.

    Parameters
    ----------
    sel : Selection
        The selected bins (``r`` in mm, ``se`` in profile units).
    K : numpy.ndarray
        Single-scattering kernel of the bins on the estimate's nodes.
    x : numpy.ndarray
        The curve on those nodes, in the data's units.
    model : Model
        M, its standard error and J on the bins (profile units).
    window_rel : float
        Half-width of the window, relative to the bin's radius.

    Returns
    -------
    int
        The number of bins kept (at least :data:`MIN_BINS`, or all when fewer).
    """
    e1 = K @ x
    var_stat = sel.se**2 + model.M_se**2
    n = e1.size
    r = np.asarray(sel.r, float)
    ok = np.ones(n, bool)
    for i in range(n):
        w = np.abs(r - r[i]) <= window_rel * r[i] + 1e-9
        s1 = float(np.sum(e1[w]))
        noise = math.sqrt(float(np.sum(var_stat[w]))) + MS_MODEL_REL * float(np.sum(model.M[w]))
        ok[i] = s1 > MIN_SS_SNR * noise and e1[i] > 0
    cut = n
    for i in np.nonzero(~ok)[0].tolist():
        if i + 2 < n and not ok[i + 1] and not ok[i + 2]:
            cut = int(i)
            break
        if i + 2 >= n:
            cut = int(i)
            break
    return max(cut, min(MIN_BINS, n))


def _subset(sel: Any, n: int) -> Any:
    if n >= sel.y.size:
        return sel
    k = slice(0, n)
    return replace(sel, lo=sel.lo[k], hi=sel.hi[k], r=sel.r[k], y=sel.y[k], se=sel.se[k], index=sel.index[k])


@dataclass(frozen=True)
class _Problem(ChannelProblem):
    """One channel's fit: what every step needs and never changes."""

    seed: int
    max_iterations: int
    edges: np.ndarray

    def gn_step(self, sub: Any, model: Model, K: np.ndarray, x: np.ndarray, previous: Any) -> Any:
        """One Gauss–Newton step on the first ``sub.y.size`` bins: the regularised solve of
        Ē − M(x) + J x = (K + J) x, the Monte Carlo and model error of M in every bin's noise."""
        k = slice(0, sub.y.size)
        return self.channel_fn(
            self.ch, sub, self.prof, method=self.method, depth_mm=float(self.calibration.depth_mm),
            sigma_t=float(self.coef.sigma_t), beam_radius_mm=float(self.calibration.beam_radius_mm),
            theta_out=self.theta_out, rule=self.rule,
            ms_profile=model.M[k] - model.J[k] @ x, ms_stderr=np.hypot(model.M_se[k], MS_MODEL_REL * model.M[k]),
            previous=previous, kernel=K[k] + model.J[k],
        )


@dataclass
class _Run:
    """The iteration's state between rounds."""

    current: Any
    n_cur: int
    n_final: int
    state: FitState
    S: np.ndarray | None = None
    paths: Any = None
    converged: bool = False
    reason_extra: str = ""
    prev_same_paths: bool = False
    anchor: Any = None
    x_size: int = -1
    mc_change: np.ndarray = field(default_factory=lambda: np.zeros(0))
    iterates: list[tuple[float, Any]] = field(default_factory=list)
    accepted: tuple[float, Any, int] | None = None
    grow: bool = False
    n_request: int = 0
    joined_from: int = 0


def _paths_for(pb: _Problem, run: _Run) -> bool:
    """Paths valid at the current curve: the recorded ones while their reweighting keeps
    :data:`MIN_EFFECTIVE_FRACTION` of the sample size, else a new trace (or more photons joined to them,
    :func:`.schedule.more_photons`).  Returns whether it traced."""
    from phasecat.pipelines.photon.paths import trace_paths

    phase = phase_of(run.current)
    need_trace, keep = run.paths is None, None
    if run.paths is not None:
        ess = run.paths.effective_fraction(run.paths.ratios(phase))
        need_trace = ess < MIN_EFFECTIVE_FRACTION
        if run.grow and not need_trace and run.paths.photons < run.n_cur:
            keep, need_trace = run.paths, True  # more photons, the valid paths kept
    run.grow = False
    if need_trace:
        scene = path_scene(pb.ch, pb.coef, pb.calibration, pb.edges, phase)
        first = keep.photons if keep is not None else 0
        new = trace_paths(scene, scene.media[0], photons=run.n_cur - first, seed=pb.seed, first_index=first,
                          forced=_schedule.current().forced)  # new photons only: the indices go on
        run.paths = keep.extended(new) if keep is not None else new
        run.joined_from = first
        run.state.photons += run.n_cur - first
        run.state.traces += 1
        if run.S is None or run.S.shape[0] != run.paths.bins:
            run.S = smoothing_matrix(run.paths.bins)
    return need_trace


def _final_photon_count(sel: Any, model: Model, n_cur: int, n_paths: float, n_final: int) -> int:
    """The final traces need only the precision the data can see (see :data:`MS_NOISE_RATIO`)."""
    ratio = float(np.median(model.M_se / np.maximum(sel.se, 1e-300)))
    for_noise = n_cur * (ratio / _schedule.current().noise_ratio) ** 2
    for_paths = _schedule.current().target_paths * n_cur / n_paths
    want = int(math.ceil(min(for_noise, for_paths) / 65536.0)) * 65536
    return int(min(max(want, n_cur), MAX_PHOTON_GROWTH * n_final))


def _rejected(run: _Run, chi2: float, n_bins: int) -> bool | None:
    """Whether the last step made the all-orders misfit far worse than its noise (at the same photon
    count: more photons shrink the Monte Carlo term of the noise and raise χ² by themselves): a step
    taken with too few photons (its Jacobian and M are noise), not a move towards the minimum.
    Back to the accepted curve with more photons (True: go on); at the final count that curve stands,
    not converged (None: stop) — a χ² within the noise proved no minimum: 4–70 % off in shape at
    σt·L ≥ 3.8.  False: the step stands."""
    acc = run.accepted
    if not (acc is not None and run.n_cur == acc[2]
            and chi2 > acc[0] + max(REJECT_CHI2_NOISE * math.sqrt(2.0 * n_bins), acc[0])):
        return False
    run.current = acc[1]
    run.anchor = None
    run.prev_same_paths = False
    run.state.rejected += 1
    if run.n_cur < run.n_final:
        run.n_cur = min(run.n_final, 4 * run.n_cur)
        run.paths = None
        return True
    run.reason_extra += (f"; the steps left the curve that fits every order best (χ²/n = "
                         f"{acc[0] / n_bins:.3g}) even at the final photon count: that curve kept")
    return None


def _iterate(pb: _Problem, run: _Run, progress: RoundCallback | None) -> None:
    """The Gauss–Newton rounds, until converged, stopped or at the round cap."""
    sel, state = pb.sel, run.state
    for _it in range(pb.max_iterations):
        need_trace = _paths_for(pb, run)
        assert run.S is not None and run.paths is not None
        model = linearise(run.paths, run.current, sel=sel, coef=pb.coef, S=run.S)
        if need_trace and run.paths.path_weight.size > 0 and (
                state.traces == 1 or (_schedule.current().jump and run.n_cur < run.n_final)):
            run.n_final = _final_photon_count(sel, model, run.n_cur, path_count(run.paths), run.n_request)
        est = run.current.estimate
        x = np.asarray(est.values, float)
        run.x_size = x.size
        K = single_scattering_kernel(sel, est.theta, coef=pb.coef, calibration=pb.calibration)
        # how well every order together explains the data with this curve (its own paths): a result
        # that does not converge is the best of the iterates, never a worse later one
        var = sel.se**2 + model.M_se**2 + (MS_MODEL_REL * model.M) ** 2
        chi2 = float(np.sum((sel.y - K @ x - model.M) ** 2 / np.maximum(var, 1e-300)))
        rejected = _rejected(run, chi2, sel.y.size)
        if rejected:
            continue
        if rejected is None:
            break
        run.accepted = (chi2, run.current, run.n_cur)
        run.iterates.append((chi2, run.current))
        # every bin enters the steps (the prior fills in where the data are weak); the measured
        # range is cut only once the curve has converged, in _final_range
        try:
            cand = pb.gn_step(sel, model, K, x, run.anchor if run.anchor is not None else est)
        except ValueError as exc:
            run.reason_extra = f"; a step failed ({exc})"
            break
        if cand.estimate is None or cand.estimate.theta.size != x.size:
            run.reason_extra = "; the node grid changed between steps"
            run.current = cand
            break
        if run.anchor is None or need_trace:
            # the prior's reference shape and weight follow the estimate only when new paths were
            # traced; between traces they stay fixed, so that the steps converge on one objective
            run.anchor = cand.estimate
        change_sigma, rel = _change(cand, run.current)
        state.history.append(rel)
        state.photon_counts.append(run.n_cur)
        if progress is not None:
            progress(MsRound(channel=pb.ch, round=len(state.history), max_rounds=pb.max_iterations,
                             rel_change=rel, photons=run.n_cur, photons_total=state.photons))
        if need_trace and state.traces > 1:
            # a step right after a retrace moves the curve by the Monte Carlo noise of E_ms (two path
            # sets of N/2 and N photons): kept as that noise's size in the final σ
            # (joined paths share the first n1 of the n2 photons: scaled to the change of independent sets)
            n1, n2 = run.joined_from, run.n_cur
            scale = math.sqrt((n2 + n1) / (n2 - n1)) if 0 < n1 < n2 else 1.0
            run.mc_change = scale * (cand.table.values_array() - run.current.table.values_array())
        run.current = cand
        same_paths = not need_trace
        small = change_sigma < TOLERANCE_SIGMA and rel < MAX_REL_CHANGE
        enough = state.traces >= 2 or not _schedule.current().jump
        if small and enough and run.n_cur >= run.n_final and (same_paths or run.prev_same_paths):
            run.converged = True
            break
        run.prev_same_paths = same_paths and small
        if rel < 3 * MAX_REL_CHANGE and (run.n_cur < run.n_final or not enough):
            more_photons(run)


def _best_iterate(run: _Run, n_theta: int) -> np.ndarray:
    """Without a fixed point: the best-fitting iterate becomes the curve; returns the spread of the
    last iterates (zero when converged), which its σ holds."""
    spread = np.zeros(n_theta)
    if not run.converged and run.iterates:
        recent = [it[1].table.values_array() for it in run.iterates[-4:]] + [run.current.table.values_array()]
        spread = np.max(recent, axis=0) - np.min(recent, axis=0)
        best = min(run.iterates, key=lambda it: it[0])[1]
        if best is not run.current:
            run.current = best
            run.reason_extra += "; returned the iterate that fits all orders best"
    return spread


def _final_range(pb: _Problem, run: _Run) -> tuple[Any, float | None]:
    """The measured range the data determine: one more step on those bins, the same paths.
    Returns (the bins of that step or None, the median E_ms/E1 or None)."""
    sel, current = pb.sel, run.current
    if not (run.paths is not None and run.S is not None and current.estimate is not None
            and current.estimate.theta.size == run.x_size):
        return None, None
    L = float(pb.calibration.depth_mm)
    model = linearise(run.paths, current, sel=sel, coef=pb.coef, S=run.S)
    est = current.estimate
    x = np.asarray(est.values, float)
    K = single_scattering_kernel(sel, est.theta, coef=pb.coef, calibration=pb.calibration)
    n_keep = determined_bins(sel, K, x, model)
    final_sub = None
    for _try in range(3):
        sub = _subset(sel, n_keep)
        try:
            cand = pb.gn_step(sub, model, K, x, run.anchor if run.anchor is not None else est)
        except ValueError:
            break
        t = cand.table
        m = np.asarray(t.measured, bool)
        v = t.values_array()
        bad = np.nonzero(m & ~(np.isfinite(v) & (v > 0)))[0]
        if not bad.size or after_inner_ringing(v, m, bad) is not None:
            # positive, or dips only where the inner edge rings: the range's start moves below
            run.current = cand
            final_sub = sub
            break
        # no measured value may be ≤ 0: end the range before the first one
        th_bad = float(t.theta_array()[bad[0]])
        n_new = int(np.searchsorted(sub.hi, L * math.tan(th_bad)) - 1)
        if n_new < MIN_BINS or n_new >= n_keep:
            break
        n_keep = n_new
    m_frac = float(np.median(model.M / np.maximum(np.abs(sel.y - model.M), 1e-300)))
    return final_sub, m_frac


def _reason(pb: _Problem, run: _Run, start_note: str, final_sub: Any, stopped_early: bool) -> str:
    state, sel, L = run.state, pb.sel, float(pb.calibration.depth_mm)
    state_note = (f"; Gauss–Newton fit of E1 + E_ms with path-reweighted Jacobians ({state.traces} traces, "
                  f"photons per trace {', '.join(str(c) for c in dict.fromkeys(state.photon_counts))})")
    reason = f"σs·L = {pb.coef.sigma_s * L:.3g}{start_note}{state_note}"
    if final_sub is not None and final_sub.y.size < sel.y.size:
        th = math.degrees(math.atan2(float(final_sub.hi[-1]), L))
        reason += (f"; measured to {th:.3g}° (beyond, the single scattering is below {MIN_SS_SNR:g}× the noise "
                   "of the data and of the multiple-scattering model)")
    if state.rejected:
        reason += (f"; {state.rejected} step(s) that made the all-orders misfit far worse were undone and "
                   "retraced with more photons")
    reason += run.reason_extra
    if not run.converged and not stopped_early:
        reason += f"; no convergence within {pb.max_iterations} iterations"
    return reason


def _widened_sigma(run: _Run, previous_curve: Any, spread: np.ndarray) -> np.ndarray:
    """σ of the final curve: its own, the linearisation error (at least the last step's change in the
    normalised curve) and the Monte Carlo change after a retrace; widened further without convergence."""
    t = run.current.table
    p = t.values_array()
    p_prev = previous_curve.table.values_array()
    sig = np.sqrt(np.asarray(t.sigma, float) ** 2 + (p - p_prev) ** 2 + run.mc_change**2)
    if not run.converged:
        history = run.state.history
        # no confident curve: widen by four times the last relative change and 10 %
        widen = 4.0 * (history[-1] if history else 1.0) ** 2
        sig = np.sqrt(sig**2 + widen * p**2 + (0.1 * p) ** 2 + spread**2)
        if not history or history[-1] > 0.05:
            # the iterates still move by more than 5 %: the curve is known to within its own local
            # level at best (the largest value of ±8 neighbouring samples: a dip to 0 is not a
            # measurement of 0)
            from scipy.ndimage import maximum_filter1d

            sig = np.maximum(sig, maximum_filter1d(np.maximum(p, 0.0), size=17, mode="nearest"))
    return sig


def _without_nonpositive(t: Any, sig: np.ndarray, report: MsCorrectionReport) -> tuple[Any, np.ndarray]:
    """No measured value may be ≤ 0: the range ends before the first one (the final step could not
    be solved on fewer bins) — or, that close to its start, such values are raised to a floor;
    beyond, the value is not a measurement."""
    p = t.values_array()
    m = np.asarray(t.measured, bool)
    bad = np.nonzero(m & ~(np.isfinite(p) & (p > 0)))[0]
    if not bad.size:
        return t, sig
    p = np.where(np.isfinite(p), np.maximum(p, 0.0), 0.0)
    first_m = int(np.argmax(m))
    th_bad = math.degrees(float(t.theta_array()[bad[0]]))
    restart = after_inner_ringing(p, m, bad)
    if restart is not None:
        # dips next to the spot with a longer positive range beyond: the inner edge rings, the range
        # starts after the ringing instead of ending at its first dip
        m[:restart] = False
        top = float(np.max(p[m]))
        sig = np.where(m, sig, np.maximum(sig, np.maximum(p, top)))
        th_start = math.degrees(float(t.theta_array()[restart]))
        report.reason += (f"; measured range starts at {th_start:.3g}° (the curve rings to ≤ 0 at "
                          f"{math.degrees(float(t.theta_array()[bad[-1]])):.3g}° next to the spot)")
    elif bad[0] - first_m >= 4:
        m[bad[0]:] = False
        top = float(np.max(p[m]))
        sig = np.where(m, sig, np.maximum(sig, np.maximum(p, top)))
        report.reason += f"; measured range ends at {th_bad:.3g}° (no positive value beyond)"
    else:
        floor = 1e-3 * float(np.max(p))
        sig = np.where(m & (p <= 0), np.maximum(sig, float(np.max(p))), sig)
        p = np.where(m, np.maximum(p, floor), p)
        report.reason += f"; values ≤ 0 from {th_bad:.3g}° raised to a floor with σ of the whole curve"
    return t.model_copy(update={"measured": m.tolist(), "values": p.tolist()}), sig


def fit_multiple_scattering(
    outcome: Any,
    *,
    ch: str,
    sel: Any,
    prof: RadialProfile,
    coef: ChannelCoefficients,
    calibration: RigCalibration,
    method: Any,
    theta_out: np.ndarray,
    rule: str,
    channel_fn: Callable[..., Any],
    seed: int,
    photons: int,
    final_photons: int,
    max_iterations: int,
    start_note: str = "",
    start_photons: int = 0,
    progress: RoundCallback | None = None,
) -> tuple[Any, MsCorrectionReport]:
    """Gauss–Newton fit of Ē = K x + M(x) from the estimate ``outcome`` (see the module docstring).

    Parameters
    ----------
    outcome : ChannelOutcome
        The start: an estimate of the channel (its nodes, measured range and data scale).
    ch, sel, prof, coef, calibration, method, theta_out, rule, channel_fn
        As for :func:`phasecat.pipelines.extract.ms.correct.correct_multiple_scattering`.
    seed : int
        The tracer's seed.
    photons : int
        The photon count of a trace far from convergence is a fraction of ``final_photons`` (at least
        ``photons`` / 4); near convergence it grows to ``final_photons``.
    final_photons : int
        Photons of the traces at convergence (raised or lowered to what the data need).
    max_iterations : int
        Round cap.
    start_note : str
        Text the report's reason carries about the start.
    start_photons : int
        Photons already traced for the start.
    progress : RoundCallback, optional
        Called after every round with its :class:`MsRound`.

    Returns
    -------
    tuple
        (the outcome of the last step, the report); a result that did not converge carries widened σ.
    """
    pb = _Problem(ch, sel, prof, coef, calibration, method, theta_out, rule, channel_fn, seed, max_iterations,
                  prof.edges_mm[: int(sel.index[-1]) + 2])
    with _schedule.use_schedule(_schedule.for_medium(float(coef.sigma_s) * float(calibration.depth_mm), photons)):
        return _fit(outcome, pb, photons=photons, final_photons=final_photons, start_note=start_note,
                    start_photons=start_photons, progress=progress)


def _fit(outcome: Any, pb: _Problem, *, photons: int, final_photons: int, start_note: str, start_photons: int,
         progress: RoundCallback | None) -> tuple[Any, MsCorrectionReport]:  # the body of the above
    ch, sel, theta_out, scout = pb.ch, pb.sel, pb.theta_out, _schedule.current().scout_divisor
    n_final = max(int(final_photons), int(photons))
    first = photons // scout if scout > 0 else max(photons // 4, int(START_PHOTON_FRACTION * n_final))
    n_cur = int(min(n_final, max(first, 20_000)))
    run = _Run(current=outcome, n_cur=n_cur, n_final=n_final, state=FitState(photons=int(start_photons)),
               mc_change=np.zeros(len(theta_out)), n_request=n_final)
    _iterate(pb, run, progress)
    stopped_early = bool(run.reason_extra)
    spread = _best_iterate(run, len(theta_out))
    previous_curve = run.current
    final_sub, m_frac = _final_range(pb, run)
    state = run.state
    report = MsCorrectionReport(
        applied=True, reason=_reason(pb, run, start_note, final_sub, stopped_early), iterations=len(state.history),
        converged=run.converged,
        ms_fraction=max(m_frac, 0.0) if m_frac is not None and math.isfinite(m_frac) else None,
        photons=state.photons, history=state.history,
    )
    sig = _widened_sigma(run, previous_curve, spread)
    t, sig = _without_nonpositive(run.current.table, sig, report)
    if t is not run.current.table:
        sync_measured(t, run.current.diagnostics)  # the flags read the (now narrower) range from there
    under = None
    if m_frac is not None and run.paths is not None:
        under = ms_sampling_flag(ch, np.bincount(run.paths.path_bin, minlength=run.paths.bins)[sel.index])
    return replace(run.current, table=t.model_copy(update={"sigma": sig.tolist()}),
                   flags=[*run.current.flags, *([under] if under is not None else [])]), report
