"""Steps both multiple-scattering methods share: the all-orders HG start of an optically thick
medium, and the estimate with a given E_ms subtracted."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from phasecat.schemas import ChannelCoefficients, EstimatorMethod, RigCalibration

from ..binning import RadialProfile
from .tracer import simulate_ms_profile, single_scattering_kernel


@dataclass(frozen=True)
class ChannelProblem:
    """One channel's multiple-scattering correction: the bins, profile, coefficients and calibration every
    step needs, and the estimator each step runs (``channel_fn``).  The fit and the fixed point add their
    own fields."""

    ch: str
    sel: Any
    prof: RadialProfile
    coef: ChannelCoefficients
    calibration: RigCalibration
    method: EstimatorMethod
    theta_out: np.ndarray
    rule: str
    channel_fn: Callable[..., Any]


def single_scattering_range(sel: Any, ms_y: np.ndarray, max_ratio: float) -> tuple[Any, np.ndarray]:
    """The bins from the inside out while E_ms stays below ``max_ratio`` × the single scattering left.

    Beyond, E1 = y − E_ms is a small difference of large numbers and no longer a measurement.

    Parameters
    ----------
    sel : Selection
        The selected bins (``y``: bin means, profile units).
    ms_y : numpy.ndarray
        E_ms per selected bin, profile units.
    max_ratio : float
        Largest E_ms / E1 kept (infinite: every bin).

    Returns
    -------
    tuple
        (the selection cut to those bins, the boolean mask of the kept bins).
    """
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


def positive_fraction(outcome: Any) -> float:
    """Fraction of the measured samples of ``outcome``'s table that are positive."""
    t = outcome.table
    return float(np.mean(np.asarray(t.values)[np.asarray(t.measured, bool)] > 0))


def parametric_start_scaled(
    sel: Any,
    *,
    channel: str,
    coef: ChannelCoefficients,
    calibration: RigCalibration,
    edges_mm: np.ndarray,
    theta: np.ndarray,
    photons: int,
    seed: int,
) -> tuple[float, int, np.ndarray, np.ndarray, float]:
    """:func:`parametric_start`, plus the fitted scale.

    Returns
    -------
    tuple
        (g, tracer runs, s·E_ms on the selected bins, its standard error, s), s in profile units
        per unit beam power.
    """
    from scipy.optimize import minimize_scalar

    from ..coverage import hg_pdf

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
    minimize_scalar(chi2, bounds=(0.0, 0.99), method="bounded", options={"xatol": 0.005, "maxiter": 14})
    if min(memo, key=lambda k: memo[k][0]) < 0.05:
        minimize_scalar(chi2, bounds=(-0.9, 0.05), method="bounded", options={"xatol": 0.005, "maxiter": 12})
    g = min(memo, key=lambda k: memo[k][0])
    _, s_best, ms_y, ms_se = memo[g]
    return g, len(memo), ms_y, ms_se, s_best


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
    """Best HG of every scattering order.

    g minimises χ² of s·(E1(g) + E_ms(g)) against the profile, with s fitted in closed form.

    Parameters
    ----------
    sel : Selection
        The selected bins of the channel's profile.
    channel : str
        Channel name.
    coef : ChannelCoefficients
        σt and σs, mm⁻¹.
    calibration : RigCalibration
        The rig (depth, beam radius in mm; screen response).
    edges_mm : numpy.ndarray
        Annulus edges of the profile up to the last selected bin, mm.
    theta : numpy.ndarray
        θ grid of the tables traced, rad.
    photons, seed : int
        Photons per trace and the tracer's seed.

    Returns
    -------
    tuple
        (g, tracer runs, s·E_ms on the selected bins, its standard error), E_ms in profile units.
    """
    g, runs, ms_y, ms_se, _ = parametric_start_scaled(
        sel, channel=channel, coef=coef, calibration=calibration, edges_mm=edges_mm, theta=theta,
        photons=photons, seed=seed,
    )
    return g, runs, ms_y, ms_se


def subtracted(
    channel_fn: Callable[..., Any], ch: str, sel: Any, prof: RadialProfile, ms_y: np.ndarray, ms_se: np.ndarray, *,
    coef: ChannelCoefficients, calibration: RigCalibration, method: EstimatorMethod, theta_out: np.ndarray,
    rule: str, max_ratio: float, previous: Any = None,
) -> Any | None:
    """The estimate with ``ms_y`` (± ``ms_se``, per selected bin, profile units) subtracted.

    Only on the bins where single scattering is left (:func:`single_scattering_range`).

    Returns
    -------
    ChannelOutcome or None
        The re-run estimate of ``channel_fn``; None when no curve comes out.
    """
    sub, keep = single_scattering_range(sel, ms_y, max_ratio)
    try:
        return channel_fn(
            ch, sub, prof, method=method, depth_mm=float(calibration.depth_mm), sigma_t=float(coef.sigma_t),
            beam_radius_mm=float(calibration.beam_radius_mm), theta_out=theta_out, rule=rule,
            ms_profile=ms_y[keep], ms_stderr=ms_se[keep], previous=previous,
        )
    except ValueError:
        return None
