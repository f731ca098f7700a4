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
follows the precision the step needs: the first traces use :data:`START_PHOTON_FRACTION` of the
photons, doubled each time the steps fall to the noise, up to the final count; convergence is
only declared on a step at the final count that reused the previous paths.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from phasecat.schemas import ChannelCoefficients, MsCorrectionReport, RigCalibration

from .binning import RadialProfile
from .coverage import sphere_weights
from .estimators import kernel_for_bins
from .quality import ms_sampling_flag, sync_measured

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
#: Bounded by the first trace's count and MAX_PHOTON_GROWTH × the requested one.
MS_NOISE_RATIO = 0.3
TARGET_PATHS = 250_000
MAX_PHOTON_GROWTH = 8
#: A step is rejected when the all-orders χ² at its curve exceeds the accepted one's by more than
#: this many times its noise √(2n) and by more than the accepted χ² itself (more than doubled).
REJECT_CHI2_NOISE = 10.0
#: Independent path sets tried at the final photon count after a rejected step, before the accepted curve
#: is kept as not converged: a step misled by one realisation's Jacobian is retried on another.
FINAL_COUNT_RETRACES = 2


@dataclass(frozen=True)
class MsRound:
    """One round of the multiple-scattering correction, as reported to a progress callback.

    ``round``: 1-based; ``max_rounds``: the iteration cap; ``rel_change``: rms relative change of the
    curve over the measured range in this round; ``photons``: photons per trace in this round;
    ``photons_total``: photons traced for this channel so far (the start included)."""

    channel: str
    round: int
    max_rounds: int
    rel_change: float
    photons: int
    photons_total: int


#: A progress callback: called once per round of the multiple-scattering correction.
RoundCallback = Callable[[MsRound], None]


def tqdm_rounds(channel: str, total: int) -> Any:
    """A tqdm bar on stderr for the rounds of one channel; returns (callback, close)."""
    import sys

    from tqdm import tqdm

    bar = tqdm(total=total, desc=f"ms correction {channel}", unit="round", file=sys.stderr, leave=False)

    def update(r: MsRound) -> None:
        bar.update(1)
        bar.set_postfix_str(f"Δ {100 * r.rel_change:.2g} %, {r.photons_total / 1e6:.2f} M photons", refresh=True)

    return update, bar.close


@dataclass
class FitState:
    """What one iteration leaves for the next (for the report and the bench)."""

    photons: int = 0
    traces: int = 0
    history: list[float] = field(default_factory=list)
    photon_counts: list[int] = field(default_factory=list)
    rejected: int = 0


def single_scattering_kernel(sel: Any, nodes: np.ndarray, *, coef: ChannelCoefficients,
                             calibration: RigCalibration) -> np.ndarray:
    """K of the selected bins on the θ ``nodes`` (rad), its columns × the screen response T(θ_node)
    of ``calibration`` (the rule of :func:`phasecat.pipelines.extract.core.estimate_channel`); the
    plain cached kernel when the rig has no screen response."""
    from phasecat.pipelines.calibration.response import response_function

    K = kernel_for_bins(sel.lo, sel.hi, nodes, depth_mm=float(calibration.depth_mm), sigma_t=float(coef.sigma_t),
                        beam_radius_mm=float(calibration.beam_radius_mm))
    fn = response_function(calibration.screen_response)
    if fn is None:
        return K
    return K * np.asarray(fn(np.asarray(nodes, float)), float)[None, :]


def _smoothing_matrix(n: int, rel_width: float = 0.04) -> np.ndarray:
    """S with S @ v = the running mean of :func:`phasecat.pipelines.photon.tally.smooth_radial`."""
    i = np.arange(n)
    half = np.maximum(1, (rel_width * i).astype(int))
    lo = np.clip(i - half, 0, n)
    hi = np.clip(i + half + 1, 0, n)
    S = np.zeros((n, n))
    for k in range(n):
        S[k, lo[k]:hi[k]] = 1.0 / (hi[k] - lo[k])
    return S


def _scene(channel: str, coef: ChannelCoefficients, calibration: RigCalibration, edges_mm: np.ndarray,
           phase: Any) -> Any:
    from phasecat.pipelines.calibration.response import tracer_weights
    from phasecat.pipelines.photon import Beam, Medium, SlabScene

    rho = float(calibration.beam_radius_mm)
    n_bins = int(edges_mm.size - 1)
    extra = max(1, n_bins // 2)  # the running mean is one-sided in the last bins: tally further
    width = float(edges_mm[-1]) / n_bins
    n_med = float(calibration.n_medium)
    return SlabScene(
        depth_mm=float(calibration.depth_mm),
        media=(Medium(channel=channel, sigma_t=float(coef.sigma_t), sigma_s=float(coef.sigma_s), phase=phase),),
        n_above=1.0, n_medium=n_med, n_below=n_med, beam=Beam("tophat", rho) if rho > 0 else Beam(),
        r_max_mm=width * (n_bins + extra), bins=n_bins + extra,
        # every path's screen weight × T at its incidence angle, as in the OpenCL tally
        screen_response=tracer_weights(calibration),
    )


#: Floor of the traced table relative to its largest value: a zero would make the path ratios and
#: the Jacobian (1/p at each event) singular.
TABLE_FLOOR = 1e-7


def _phase_of(outcome: Any) -> Any:
    from phasecat.pipelines.phase import TabulatedPhase

    t = outcome.table
    v = np.nan_to_num(t.values_array(), nan=0.0, posinf=0.0)
    return TabulatedPhase(t.theta_array(), np.maximum(v, TABLE_FLOOR * float(np.max(v))))


def _measured_nodes(outcome: Any, nodes: np.ndarray) -> tuple[float, float]:
    t = outcome.table
    th = t.theta_array()[np.asarray(t.measured, bool)]
    return float(max(th[0], nodes[0])), float(th[-1])


def _node_sphere_weights(outcome: Any, nodes: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """ω_j = ∂N/∂x_j: the table samples in the measured range interpolate the nodes linearly; the
    fill below and above it counts for the first and last node it is matched to."""
    from .core import _interp_matrix

    t = outcome.table
    th = t.theta_array()
    p = t.values_array()
    m = np.asarray(t.measured, bool)
    w = sphere_weights(th)
    omega = w[m] @ _interp_matrix(nodes, th[m])
    for side, t_end in ((th < th[m][0], lo), (th > th[m][-1], hi)):
        k = int(np.argmin(np.abs(nodes - t_end)))
        p_end = float(np.interp(t_end, th, p))
        if p_end > 0:
            omega[k] += float(np.sum(w[side] * p[side])) / p_end
    return omega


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
    """``template`` (an estimate's outcome: nodes, measured range) with its curve replaced by HG(g)
    and its data scale N_x by ``scale`` (profile units × sr⁻¹ per unit ∫p dω)."""
    from .coverage import hg_pdf

    t = template.table
    th = t.theta_array()
    p = hg_pdf(th, g)
    p = p / float(sphere_weights(th) @ p)
    est = template.estimate
    x = scale * hg_pdf(np.asarray(est.theta, float), g) / float(sphere_weights(th) @ hg_pdf(th, g))
    new_est = replace(est, values=x, model=None, reference=np.maximum(x, 1e-300))
    table = t.model_copy(update={"values": p.tolist()})
    return replace(template, table=table, estimate=new_est, raw_scale_norm=float(scale))


@dataclass
class _Model:
    """M(x_k), its standard error and J on the selected bins (profile units)."""

    M: np.ndarray
    M_se: np.ndarray
    J: np.ndarray
    ess: float


def _linearise(paths: Any, outcome: Any, *, sel: Any, coef: ChannelCoefficients, S: np.ndarray) -> _Model:
    est = outcome.estimate
    nodes = np.asarray(est.theta, float)
    phase = _phase_of(outcome)
    r = paths.ratios(phase)
    ess = paths.effective_fraction(r)
    E, E_se = paths.irradiance(ratios=r)
    lo, hi = _measured_nodes(outcome, nodes)
    H, C = paths.jacobian(nodes, phase, ratios=r, theta_range=(lo, hi), extend_ends=True)
    omega = _node_sphere_weights(outcome, nodes, lo, hi)
    free = (nodes >= lo - 1e-12) & (nodes <= hi + 1e-12)
    ss = float(coef.sigma_s)
    N = float(outcome.raw_scale_norm)
    Es = S @ E
    Es_se = np.sqrt((S * S) @ (E_se * E_se))
    Hs = S @ H
    Cs = S @ C
    J = (Hs + Cs[:, None] * (omega * free)[None, :]) / ss
    J[:, ~free] = 0.0
    idx = sel.index
    return _Model(M=N / ss * Es[idx], M_se=N / ss * Es_se[idx], J=J[idx], ess=ess)


def _after_inner_ringing(p: np.ndarray, measured: np.ndarray, bad: np.ndarray, *, min_left: int = 30) -> int | None:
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


def determined_bins(sel: Any, K: np.ndarray, x: np.ndarray, model: _Model, *, window_rel: float = 0.08) -> int:
    """How many bins (from the inside out) the data determine: the single scattering K x of a window
    of neighbouring bins (±``window_rel``·r) stays above :data:`MIN_SS_SNR` times the noise of that
    window (data, Monte Carlo noise of M and the model error :data:`MS_MODEL_REL`·M, the latter
    correlated across the window).  Isolated failing bins are tolerated: the cut is at the first of
    three consecutive ones."""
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

    ``progress``: called after every round with its :class:`MsRound`.

    ``photons``: the photon count of a trace far from convergence is a fraction of ``final_photons``
    (at least ``photons`` / 4); near convergence it grows to ``final_photons``.  Returns the outcome
    of the last step and the report; a result that did not converge carries widened σ.
    """
    from phasecat.pipelines.photon.paths import trace_paths

    L = float(calibration.depth_mm)
    last = int(sel.index[-1])
    edges = prof.edges_mm[: last + 2]

    def gn_step(sub: Any, model: _Model, K: np.ndarray, x: np.ndarray, previous: Any) -> Any:
        """One Gauss–Newton step on the first ``sub.y.size`` bins: the regularised solve of
        Ē − M(x) + J x = (K + J) x, the Monte Carlo and model error of M in every bin's noise."""
        k = slice(0, sub.y.size)
        return channel_fn(
            ch, sub, prof, method=method, depth_mm=L, sigma_t=float(coef.sigma_t),
            beam_radius_mm=float(calibration.beam_radius_mm), theta_out=theta_out, rule=rule,
            ms_profile=model.M[k] - model.J[k] @ x, ms_stderr=np.hypot(model.M_se[k], MS_MODEL_REL * model.M[k]),
            previous=previous, kernel=K[k] + model.J[k],
        )

    n_final = max(int(final_photons), int(photons))
    n_cur = int(min(n_final, max(photons // 4, int(START_PHOTON_FRACTION * n_final), 20_000)))
    state = FitState(photons=int(start_photons))
    S: np.ndarray | None = None
    paths = None
    current = outcome
    converged = False
    reason_extra = ""
    sub = sel
    prev_same_paths = False
    anchor = None
    mc_change = np.zeros(len(theta_out))
    iterates: list[tuple[float, Any]] = []
    accepted: tuple[float, Any, int] | None = None
    path_seed = int(seed)
    retraces_left = FINAL_COUNT_RETRACES
    for _it in range(max_iterations):
        phase = _phase_of(current)
        need_trace = paths is None
        if paths is not None:
            ess = paths.effective_fraction(paths.ratios(phase))
            need_trace = ess < MIN_EFFECTIVE_FRACTION
        if need_trace:
            scene = _scene(ch, coef, calibration, edges, phase)
            paths = trace_paths(scene, scene.media[0], photons=n_cur, seed=path_seed)
            state.photons += n_cur
            state.traces += 1
            if S is None or S.shape[0] != paths.bins:
                S = _smoothing_matrix(paths.bins)
        assert S is not None and paths is not None
        model = _linearise(paths, current, sel=sel, coef=coef, S=S)
        if need_trace and state.traces == 1 and paths.path_weight.size > 0:
            # the final traces need only the precision the data can see (see MS_NOISE_RATIO)
            ratio = float(np.median(model.M_se / np.maximum(sel.se, 1e-300)))
            for_noise = n_cur * (ratio / MS_NOISE_RATIO) ** 2
            for_paths = TARGET_PATHS * n_cur / paths.path_weight.size
            want = int(math.ceil(min(for_noise, for_paths) / 65536.0)) * 65536
            n_final = int(min(max(want, n_cur), MAX_PHOTON_GROWTH * n_final))
        est = current.estimate
        x = np.asarray(est.values, float)
        K = single_scattering_kernel(sel, est.theta, coef=coef, calibration=calibration)
        # how well every order together explains the data with this curve (its own paths): a result
        # that does not converge is the best of the iterates, never a worse later one
        var = sel.se**2 + model.M_se**2 + (MS_MODEL_REL * model.M) ** 2
        chi2 = float(np.sum((sel.y - K @ x - model.M) ** 2 / np.maximum(var, 1e-300)))
        n_bins = sel.y.size
        if (accepted is not None and n_cur == accepted[2]
                and chi2 > accepted[0] + max(REJECT_CHI2_NOISE * math.sqrt(2.0 * n_bins), accepted[0])):
            # the last step made the all-orders misfit far worse than its noise (at the same photon
            # count: more photons shrink the Monte Carlo term of the noise and raise χ² by themselves):
            # a step taken with too few photons (its Jacobian and M are noise), not a move towards the
            # minimum.  Back to the accepted curve with more photons; at the final count that curve
            # stands, not converged (a χ² within the noise proved no minimum: 4–70 % off in shape at
            # σt·L ≥ 3.8)
            current = accepted[1]
            anchor = None
            prev_same_paths = False
            state.rejected += 1
            if n_cur < n_final:
                n_cur = min(n_final, 4 * n_cur)
                paths = None
                continue
            if retraces_left > 0:
                # the same count, independent photons: the next linearisation owes nothing to this one's noise
                retraces_left -= 1
                path_seed += 1_000_003
                paths = None
                continue
            reason_extra += (f"; the steps left the curve that fits every order best (χ²/n = "
                             f"{accepted[0] / n_bins:.3g}) even at the final photon count: that curve kept")
            break
        accepted = (chi2, current, n_cur)
        iterates.append((chi2, current))
        # every bin enters the steps (the prior fills in where the data are weak); the measured
        # range is cut only once the curve has converged, below
        sub = sel
        try:
            cand = gn_step(sub, model, K, x, anchor if anchor is not None else est)
        except ValueError as exc:
            reason_extra = f"; a step failed ({exc})"
            break
        if cand.estimate is None or cand.estimate.theta.size != x.size:
            reason_extra = "; the node grid changed between steps"
            current = cand
            break
        if anchor is None or need_trace:
            # the prior's reference shape and weight follow the estimate only when new paths were
            # traced; between traces they stay fixed, so that the steps converge on one objective
            anchor = cand.estimate
        change_sigma, rel = _change(cand, current)
        state.history.append(rel)
        state.photon_counts.append(n_cur)
        if progress is not None:
            progress(MsRound(channel=ch, round=len(state.history), max_rounds=max_iterations, rel_change=rel,
                             photons=n_cur, photons_total=state.photons))
        if need_trace and state.traces > 1:
            # a step right after a retrace moves the curve by the Monte Carlo noise of E_ms (two path
            # sets of N/2 and N photons): kept as that noise's size in the final σ
            mc_change = cand.table.values_array() - current.table.values_array()
        current = cand
        same_paths = not need_trace
        small = change_sigma < TOLERANCE_SIGMA and rel < MAX_REL_CHANGE
        if small and n_cur >= n_final and (same_paths or prev_same_paths):
            converged = True
            break
        prev_same_paths = same_paths and small
        if rel < 3 * MAX_REL_CHANGE and n_cur < n_final:
            n_cur = min(n_final, 4 * n_cur)
            paths = None  # retrace at the current curve with more photons
    stopped_early = bool(reason_extra)
    spread = np.zeros(len(theta_out))
    if not converged and iterates:
        # no fixed point: the best-fitting iterate, with σ that holds the spread of the last ones
        recent = [it[1].table.values_array() for it in iterates[-4:]] + [current.table.values_array()]
        spread = np.max(recent, axis=0) - np.min(recent, axis=0)
        best = min(iterates, key=lambda it: it[0])[1]
        if best is not current:
            current = best
            reason_extra += "; returned the iterate that fits all orders best"
    previous_curve = current
    final_sub = None
    if paths is not None and S is not None and current.estimate is not None and current.estimate.theta.size == x.size:
        # the measured range the data determine: one more step on those bins, the same paths
        model = _linearise(paths, current, sel=sel, coef=coef, S=S)
        est = current.estimate
        x = np.asarray(est.values, float)
        K = single_scattering_kernel(sel, est.theta, coef=coef, calibration=calibration)
        n_keep = determined_bins(sel, K, x, model)
        for _try in range(3):
            sub = _subset(sel, n_keep)
            try:
                cand = gn_step(sub, model, K, x, anchor if anchor is not None else est)
            except ValueError:
                break
            t = cand.table
            m = np.asarray(t.measured, bool)
            v = t.values_array()
            bad = np.nonzero(m & ~(np.isfinite(v) & (v > 0)))[0]
            if not bad.size:
                current = cand
                final_sub = sub
                break
            # no measured value may be ≤ 0: end the range before the first one
            th_bad = float(t.theta_array()[bad[0]])
            n_new = int(np.searchsorted(sub.hi, L * math.tan(th_bad)) - 1)
            if n_new < MIN_BINS or n_new >= n_keep:
                break
            n_keep = n_new
        m_frac = float(np.median(model.M / np.maximum(np.abs(sel.y - model.M), 1e-300)))
        under = ms_sampling_flag(ch, np.bincount(paths.path_bin, minlength=paths.bins)[sel.index])
    else:
        m_frac, under = None, None
    state_note = (f"; Gauss–Newton fit of E1 + E_ms with path-reweighted Jacobians ({state.traces} traces, "
                  f"photons per trace {', '.join(str(c) for c in dict.fromkeys(state.photon_counts))})")
    reason = f"σs·L = {coef.sigma_s * L:.3g}{start_note}{state_note}"
    if final_sub is not None and final_sub.y.size < sel.y.size:
        th = math.degrees(math.atan2(float(final_sub.hi[-1]), L))
        reason += (f"; measured to {th:.3g}° (beyond, the single scattering is below {MIN_SS_SNR:g}× the noise "
                   "of the data and of the multiple-scattering model)")
    if state.rejected:
        reason += (f"; {state.rejected} step(s) that made the all-orders misfit far worse were undone and "
                   "retraced with more or independent photons")
    reason += reason_extra
    if not converged and not stopped_early:
        reason += f"; no convergence within {max_iterations} iterations"
    report = MsCorrectionReport(
        applied=True, reason=reason, iterations=len(state.history), converged=converged,
        ms_fraction=max(m_frac, 0.0) if m_frac is not None and math.isfinite(m_frac) else None,
        photons=state.photons, history=state.history,
    )
    t = current.table
    p = t.values_array()
    # the linearisation error: at least the last step's change (in the normalised curve)
    p_prev = previous_curve.table.values_array()
    sig = np.sqrt(np.asarray(t.sigma, float) ** 2 + (p - p_prev) ** 2 + mc_change**2)
    if not converged:
        # no confident curve: widen by four times the last relative change and 10 %
        widen = 4.0 * (state.history[-1] if state.history else 1.0) ** 2
        sig = np.sqrt(sig**2 + widen * p**2 + (0.1 * p) ** 2 + spread**2)
        if not state.history or state.history[-1] > 0.05:
            # the iterates still move by more than 5 %: the curve is known to within its own local
            # level at best (the largest value of ±8 neighbouring samples: a dip to 0 is not a
            # measurement of 0)
            from scipy.ndimage import maximum_filter1d

            sig = np.maximum(sig, maximum_filter1d(np.maximum(p, 0.0), size=17, mode="nearest"))
    m = np.asarray(t.measured, bool)
    bad = np.nonzero(m & ~(np.isfinite(p) & (p > 0)))[0]
    if bad.size:
        # no measured value may be ≤ 0: the range ends before the first one (the final step could not
        # be solved on fewer bins); beyond, the value is not a measurement
        p = np.where(np.isfinite(p), np.maximum(p, 0.0), 0.0)
        first_m = int(np.argmax(m))
        th_bad = math.degrees(float(t.theta_array()[bad[0]]))
        restart = _after_inner_ringing(p, m, bad)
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
        t = t.model_copy(update={"measured": m.tolist(), "values": p.tolist()})
        sync_measured(t, current.diagnostics)  # the flags read the (now narrower) range from there
    current = replace(current, table=t.model_copy(update={"sigma": sig.tolist()}),
                      flags=[*current.flags, *([under] if under is not None else [])])
    return current, report
