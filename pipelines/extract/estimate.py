"""One channel's single-scattering estimate as an outcome: an estimator on the selected bins, mapped
onto the output θ grid, filled and normalised over the sphere, with its table and diagnostics."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from phasecat.schemas import (
    Channel,
    ChannelDiagnostics,
    EstimatorMethod,
    PhaseFunctionTable,
    Provenance,
    QualityFlag,
)

from .binning import RadialProfile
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
from .frontend import Selection
from .linalg import interp_matrix
from .version import ALGORITHM_VERSION

#: A single-scattering estimate whose best HG / 2HG fit misses it by more than this rms (in ln p), or
#: that is zero at more than :data:`START_MAX_ZERO_FRACTION` of the measured angles, holds so much
#: multiple scattering that it cannot start the correction; the all-orders HG fit starts it instead.
START_MAX_RMS_LOG = 0.5
START_MAX_ZERO_FRACTION = 0.05


@dataclass
class ChannelOutcome:
    """One channel's estimate: its table and diagnostics, the flags it raised, the estimator's own
    result on its nodes, the bins it used and the scale of the raw (profile-unit) estimate."""

    table: PhaseFunctionTable
    diagnostics: ChannelDiagnostics
    flags: list[QualityFlag] = field(default_factory=list)
    estimate: Estimate | None = None
    selection: Selection | None = None
    raw_scale_norm: float = 1.0  # sphere integral of the raw-scale estimate
    scale_rel_std: float = 0.0  # relative 1σ of that integral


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

    Parameters
    ----------
    sel : Selection
        The bins (radii in mm, means and standard errors in profile units).
    method : EstimatorMethod
        paper, exact (derivative estimators) or inverse.
    depth_mm, beam_radius_mm : float
        Liquid depth L and beam radius, mm.
    sigma_t : float
        Attenuation coefficient, mm⁻¹.
    theta_out : numpy.ndarray
        Output θ grid, rad.
    rule : str
        Regularisation weight rule of the inverse estimator.
    ms_profile, ms_stderr : numpy.ndarray, optional
        Multiple scattering (± its standard error) to subtract per bin, profile units.
    reference : numpy.ndarray, optional
        Reference shape of the inverse's prior on its nodes.
    kernel : numpy.ndarray, optional
        The inverse's forward matrix (bins × nodes), replacing the single-scattering kernel.
    previous : Estimate, optional
        An earlier estimate on the same nodes: its regularisation starts the weight search.
    screen_response : callable, optional
        T(θ), θ in rad.

    Returns
    -------
    tuple
        (estimate, values_out, cov_or_var_out, measured_out) in the raw (profile) scale.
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
    M = interp_matrix(nodes, tm)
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

    Parameters
    ----------
    theta_out : numpy.ndarray
        Output θ grid, rad.
    raw, cov : numpy.ndarray
        The raw-scale estimate on ``theta_out`` (profile units) and its covariance.
    measured : numpy.ndarray
        Boolean mask of the measured samples.

    Returns
    -------
    tuple
        (filled, p in sr⁻¹, its 1σ, relative 1σ of the scale).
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
    sig[~measured] = _fill_sigma(theta_out, p, sig, measured, filled.alternative / N, rel_N)
    return filled, p, sig, rel_N


#: Relative σ of a fill far from the data at least (the model is an assumption, however well it fits).
FILL_REL_FLOOR = 0.1
REL_CAP = 1e3


def _fill_sigma(theta: np.ndarray, p: np.ndarray, sig: np.ndarray, measured: np.ndarray, alt: np.ndarray,
                rel_n: float) -> np.ndarray:
    """1σ of the filled (unmeasured) samples: continuous with the data's σ at each end of the measured range
    and growing away from it to the fills' spread (the runner-up model, at least FILL_REL_FLOOR), with
    the normalisation's part: rel² = rel_edge² + (spread² + floor²)(1 − e^(−x))² + rel_N², x the distance
    from the end in ln(θ + θc) over the join's decay length."""
    from .coverage import edge_distance

    idx = np.flatnonzero(measured)
    edge = np.where(theta < theta[idx[0]], idx[0], idx[-1])
    # relative terms capped at 10³ (beyond, a σ says nothing more): an edge or fill value of 0 must not overflow
    rel_edge = np.minimum(sig[edge] / np.maximum(p[edge], 1e-300), REL_CAP)
    grow = 1.0 - np.exp(-edge_distance(theta, measured))
    spread = np.minimum(np.abs(alt - p) / np.maximum(p, 1e-300), REL_CAP)
    rel = np.sqrt(rel_edge**2 + (spread**2 + FILL_REL_FLOOR**2) * grow**2 + rel_n**2)
    return np.maximum(p * rel, np.abs(alt - p))[~measured]


def channel_outcome(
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
    """The normalised estimate of channel ``ch`` with its table and diagnostics.

    The arguments are those of :func:`estimate_channel` (``prof``: the channel's profile, unused
    beyond its selection); the multiple-scattering correction re-runs it with ``ms_profile``.

    Raises
    ------
    ValueError
        When fewer than four output angles fall in the measured range, or the estimate leaves no curve.
    """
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
    share(table, diag)
    return ChannelOutcome(
        table=table, diagnostics=diag, estimate=est, selection=sel, raw_scale_norm=filled.norm, scale_rel_std=rel_n
    )


def share(table: PhaseFunctionTable, diag: ChannelDiagnostics) -> None:
    """Mass and part of g over the measured angles, from the (final) normalised table, into ``diag``."""
    mass, gm = measured_share(table.theta_array(), np.clip(table.values_array(), 0.0, None),
                              np.asarray(table.measured, bool))
    diag.mass_measured = float(max(mass, 0.0))
    diag.g_measured = float(gm)


def unusable_start(outcome: ChannelOutcome | None) -> str | None:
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
