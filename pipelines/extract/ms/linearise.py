"""M(x), its Monte Carlo error and the Jacobian J on the selected bins, from photon paths recorded
once and reweighted to the current curve (the linearisation of the Gauss–Newton fit, :mod:`.fit`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from phasecat.schemas import ChannelCoefficients

from ..coverage import sphere_weights
from ..linalg import interp_matrix


def smoothing_matrix(n: int, rel_width: float = 0.04) -> np.ndarray:
    """S with S @ v = the running mean of :func:`phasecat.pipelines.photon.tally.smooth_radial`.

    Parameters
    ----------
    n : int
        Number of radial bins.
    rel_width : float
        Half-width of the running mean relative to the bin index (at least one bin).

    Returns
    -------
    numpy.ndarray
        S (n × n), each row the weights of one bin's mean.
    """
    i = np.arange(n)
    half = np.maximum(1, (rel_width * i).astype(int))
    lo = np.clip(i - half, 0, n)
    hi = np.clip(i + half + 1, 0, n)
    S = np.zeros((n, n))
    for k in range(n):
        S[k, lo[k]:hi[k]] = 1.0 / (hi[k] - lo[k])
    return S


#: Floor of the traced table relative to its largest value: a zero would make the path ratios and
#: the Jacobian (1/p at each event) singular.
TABLE_FLOOR = 1e-7


#: (table, its phase function) of the last call, one tuple so that threads never pair one's table with
#: another's phase function.
_LAST_PHASE: list[tuple[Any, Any] | None] = [None]


def phase_of(outcome: Any) -> Any:
    """The outcome's table as the tracer's tabulated phase function (θ in rad; non-finite values as 0,
    floored at :data:`TABLE_FLOOR` × its largest value).  The same table gives the same object again
    (the paths cache their evaluations by the phase function's identity)."""
    from phasecat.pipelines.phase import TabulatedPhase

    t = outcome.table
    last = _LAST_PHASE[0]
    if last is not None and last[0] is t:
        return last[1]
    v = np.nan_to_num(t.values_array(), nan=0.0, posinf=0.0)
    phase = TabulatedPhase(t.theta_array(), np.maximum(v, TABLE_FLOOR * float(np.max(v))))
    _LAST_PHASE[0] = (t, phase)
    return phase


def _measured_nodes(outcome: Any, nodes: np.ndarray) -> tuple[float, float]:
    t = outcome.table
    th = t.theta_array()[np.asarray(t.measured, bool)]
    return float(max(th[0], nodes[0])), float(th[-1])


def _node_sphere_weights(outcome: Any, nodes: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """ω_j = ∂N/∂x_j: the table samples in the measured range interpolate the nodes linearly; the
    fill below and above it counts for the first and last node it is matched to."""
    t = outcome.table
    th = t.theta_array()
    p = t.values_array()
    m = np.asarray(t.measured, bool)
    w = sphere_weights(th)
    omega = w[m] @ interp_matrix(nodes, th[m])
    for side, t_end in ((th < th[m][0], lo), (th > th[m][-1], hi)):
        k = int(np.argmin(np.abs(nodes - t_end)))
        p_end = float(np.interp(t_end, th, p))
        if p_end > 0:
            omega[k] += float(np.sum(w[side] * p[side])) / p_end
    return omega


@dataclass
class Model:
    """M(x_k), its standard error and J on the selected bins (profile units)."""

    M: np.ndarray
    M_se: np.ndarray
    J: np.ndarray
    ess: float


def linearise(paths: Any, outcome: Any, *, sel: Any, coef: ChannelCoefficients, S: np.ndarray) -> Model:
    """M and J at the curve of ``outcome``, from the recorded ``paths`` reweighted to it.

    M(x) = N_x/σs · E_ms(x/N_x) on the bins; J = ∂M/∂x on the estimate's nodes, the sphere integral
    N_x's own dependence on x included (zero for the nodes outside the measured range).

    Parameters
    ----------
    paths : PathSample
        Photon paths of order ≥ 2 traced once (:mod:`phasecat.pipelines.photon.paths`).
    outcome : ChannelOutcome
        The current curve: its table, the estimate's nodes (rad) and the data scale N_x.
    sel : Selection
        The selected bins (``index`` into the traced annuli).
    coef : ChannelCoefficients
        σs, mm⁻¹.
    S : numpy.ndarray
        The tally's running mean (:func:`smoothing_matrix`).

    Returns
    -------
    Model
        M, its standard error and J on the bins (profile units), and the reweighting's effective
        sample fraction.
    """
    est = outcome.estimate
    nodes = np.asarray(est.theta, float)
    phase = phase_of(outcome)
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
    return Model(M=N / ss * Es[idx], M_se=N / ss * Es_se[idx], J=J[idx], ess=ess)
