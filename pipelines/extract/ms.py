"""Multiple-scattering correction: estimate p → simulate E_ms with p → subtract → re-estimate.

The photon tracer (``pipelines.photon``) gives the screen irradiance of two or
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

from schemas import ChannelCoefficients, EstimatorMethod, MsCorrectionReport, RigCalibration

from .binning import RadialProfile

#: Stop when max |Δp| / σ over the measured range falls below this.
TOLERANCE_SIGMA = 0.5


def _smooth(values: np.ndarray, stderr: np.ndarray, rel_width: float = 0.04) -> tuple[np.ndarray, np.ndarray]:
    """Running mean over ±rel_width·i bins (E_ms is broad: smoothing trades Monte Carlo noise for
    nothing); the standard error shrinks with the window."""
    n = values.size
    c = np.concatenate([[0.0], np.cumsum(values)])
    c2 = np.concatenate([[0.0], np.cumsum(stderr**2)])
    i = np.arange(n)
    half = np.maximum(1, (rel_width * i).astype(int))
    lo = np.clip(i - half, 0, n)
    hi = np.clip(i + half + 1, 0, n)
    cnt = hi - lo
    return (c[hi] - c[lo]) / cnt, np.sqrt((c2[hi] - c2[lo])) / cnt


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
    from pipelines.phase import TabulatedPhase
    from pipelines.photon import Beam, Medium, SlabScene, simulate

    phase = TabulatedPhase(theta, np.clip(values, 0.0, None))
    rho = float(calibration.beam_radius_mm)
    beam = Beam("tophat", rho) if rho > 0 else Beam()
    n_med = float(calibration.n_medium)
    scene = SlabScene(
        depth_mm=float(calibration.depth_mm),
        media=(Medium(channel=channel, sigma_t=float(coef.sigma_t), sigma_s=float(coef.sigma_s), phase=phase),),
        n_above=1.0 if n_med == 1.0 else 1.0, n_medium=n_med, n_below=n_med,
        beam=beam, r_max_mm=float(edges_mm[-1]), bins=int(edges_mm.size - 1),
    )
    out = simulate(scene, photons=int(photons), seed=int(seed), engine="mc")
    ch = out.channels[0]
    return _smooth(np.asarray(ch.radial[2], float), np.asarray(ch.radial_stderr[2], float))


def correct_multiple_scattering(
    outcome: Any,
    *,
    ch: str,
    prof: RadialProfile,
    coef: ChannelCoefficients | None,
    calibration: RigCalibration,
    method: EstimatorMethod,
    theta_out: np.ndarray,
    rule: str,
    channel_fn: Callable[..., Any],
    seed: int = 1,
    photons: int = 400_000,
    max_iterations: int = 8,
    tolerance: float = TOLERANCE_SIGMA,
) -> tuple[Any, MsCorrectionReport]:
    """Iterate the correction from ``outcome`` (the uncorrected estimate of one channel).

    Returns (corrected outcome, report).  ``channel_fn`` re-runs the estimate with ``ms_profile``.
    """
    assert coef is not None and coef.sigma_s > 0
    sel = outcome.selection
    last = int(sel.index[-1])
    edges = prof.edges_mm[: last + 2]
    L = float(calibration.depth_mm)
    history: list[float] = []
    fractions: list[float] = []
    current = outcome
    converged = False
    total_photons = 0
    diverging = False
    for _it in range(max_iterations):
        table = current.table
        theta = table.theta_array()
        e_ms, e_ms_se = simulate_ms_profile(
            theta, table.values_array(), channel=ch, coef=coef, calibration=calibration, edges_mm=edges,
            photons=photons, seed=seed,
        )
        total_photons += photons
        scale = current.raw_scale_norm / float(coef.sigma_s)  # profile units per unit beam power
        ms_y = scale * e_ms[sel.index]
        ms_se = scale * e_ms_se[sel.index]
        new = channel_fn(
            ch, sel, prof, method=method, depth_mm=L, sigma_t=float(coef.sigma_t),
            beam_radius_mm=float(calibration.beam_radius_mm), theta_out=theta_out, rule=rule,
            ms_profile=ms_y, ms_stderr=ms_se,
        )
        m = np.asarray(new.table.measured, bool)
        p_new = new.table.values_array()
        p_old = current.table.values_array()
        s_new = np.maximum(np.asarray(new.table.sigma, float), 1e-300)
        change_sigma = float(np.max(np.abs(p_new[m] - p_old[m]) / s_new[m]))
        rel = float(np.sqrt(np.mean(((p_new[m] - p_old[m]) / np.maximum(p_new[m], 1e-300)) ** 2)))
        history.append(rel)
        fractions.append(float(np.median(ms_y / np.maximum(np.abs(sel.y - ms_y), 1e-300))))
        current = new
        if change_sigma < tolerance:
            converged = True
            break
        if len(history) >= 3 and history[-1] > 0.9 * history[-2] and history[-2] > 0.9 * history[-3]:
            diverging = True
            break
    reason = f"σs·L = {coef.sigma_s * L:.3g}: E_ms simulated with the current estimate and subtracted"
    if diverging:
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
        # do not hand out a confident curve: widen the measured uncertainty by the last change
        t = current.table
        p = t.values_array()
        prev = np.asarray(p_old)
        sig = np.sqrt(np.asarray(t.sigma, float) ** 2 + (p - prev) ** 2 * 4.0)
        current = replace(current, table=t.model_copy(update={"sigma": sig.tolist()}))
    return current, report
