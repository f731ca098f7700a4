"""A curve left without the multiple-scattering correction: the bias it carries, in σ and in a flag.

With ``ms_correction`` off the estimate reads every order's light as single scattering.  Where the
coefficients are known, one short trace of the uncorrected curve predicts E_ms on the profile's annuli
(in the data's units, M = N_x/σs · E_ms, as the correction itself models it); E_ms/E1 per annulus, at
the annulus' angle θ = atan(r/L), is the relative excess of the estimate there, and after the
normalisation the curve's shape is off by

    b(θ) = (1 + r(θ)) / (1 + r̄) − 1,     r̄ the mass-weighted mean of r over the measured range.

That bias joins σ in quadrature (so the stated σ covers it), and when it exceeds the tolerance the
result carries the warning ``ms_uncorrected`` naming it: a user who turned the correction off learns
what it cost.  The trace is :data:`PREDICTION_PHOTONS` photons of the tracer (well under a second on
a CPU), against the correction's several million.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from phasecat.schemas import Channel, ChannelCoefficients, MsCorrectionReport, QualityFlag, RigCalibration

from ..coverage import sphere_weights
from .tracer import simulate_ms_profile

#: Photons of the prediction trace.
PREDICTION_PHOTONS = 200_000
#: A predicted shape bias above this (relative, anywhere in the measured range) is a warning …
BIAS_TOLERANCE = 0.01
#: … and so is one above this many times the curve's own median relative σ.
BIAS_SIGMA = 2.0


def predicted_bias(outcome: Any, *, ch: str, prof: Any, coef: ChannelCoefficients, calibration: RigCalibration,
                   seed: int) -> tuple[np.ndarray, float]:
    """(b(θ) on the table's grid, the largest E_ms/E1 over the measured annuli) of an uncorrected estimate."""
    t = outcome.table
    theta = t.theta_array()
    sel = outcome.selection
    last = int(sel.index[-1])
    edges = np.asarray(prof.edges_mm[: last + 2], float)
    e_ms, _ = simulate_ms_profile(theta, t.values_array(), channel=ch, coef=coef, calibration=calibration,
                                  edges_mm=edges, photons=PREDICTION_PHOTONS, seed=seed)
    m_data = float(outcome.raw_scale_norm) / float(coef.sigma_s) * e_ms  # E_ms in the profile's units
    y = np.asarray(sel.y, float)
    m_sel = m_data[np.asarray(sel.index, int)]
    e1 = np.maximum(y - m_sel, 1e-3 * np.abs(y) + 1e-300)
    ratio = np.clip(m_sel / e1, 0.0, 10.0)
    th_bins = np.arctan(np.asarray(sel.r, float) / float(calibration.depth_mm))
    order = np.argsort(th_bins)
    measured = np.asarray(t.measured, bool) if t.measured is not None else np.ones(theta.size, bool)
    r = np.interp(theta, th_bins[order], ratio[order])
    w = sphere_weights(theta) * t.values_array() * measured
    r_bar = float(w @ r / w.sum()) if w.sum() > 0 else 0.0
    bias = np.where(measured, (1.0 + r) / (1.0 + r_bar) - 1.0, 0.0)
    return bias, float(ratio.max()) if ratio.size else 0.0


def account_uncorrected(outcome: Any, report: MsCorrectionReport, *, ch: str, prof: Any,
                        coef: ChannelCoefficients | None, calibration: RigCalibration, seed: int) -> MsCorrectionReport:
    """Widen σ of an uncorrected estimate by its predicted bias and flag it (see the module docstring).

    Returns the report with ``ms_fraction`` (the largest E_ms/E1 over the measured annuli) filled in;
    leaves everything as it is without coefficients or an estimate.
    """
    if outcome is None or coef is None or not coef.sigma_s > 0 or outcome.table.sigma is None:
        return report
    bias, worst = predicted_bias(outcome, ch=ch, prof=prof, coef=coef, calibration=calibration, seed=seed)
    t = outcome.table
    p = t.values_array()
    sigma = np.asarray(t.sigma, float)
    measured = np.asarray(t.measured, bool) if t.measured is not None else np.ones(p.size, bool)
    rel = sigma[measured] / np.maximum(p[measured], 1e-300)
    largest = float(np.max(np.abs(bias[measured]))) if measured.any() else 0.0
    new_sigma = np.where(measured, np.hypot(sigma, p * bias), sigma)
    outcome.table = t.model_copy(update={"sigma": new_sigma.tolist()})
    if largest > BIAS_TOLERANCE or largest > BIAS_SIGMA * float(np.median(rel)):
        at = float(np.degrees(t.theta_array()[measured][int(np.argmax(np.abs(bias[measured])))]))
        outcome.flags.append(QualityFlag(
            code="ms_uncorrected", channel=Channel(ch), severity="warning",
            message=f"the multiple-scattering correction is off, and multiple scattering is predicted at up to "
            f"{100 * worst:.1f} % of the single-scattering signal: the curve's shape is off by up to "
            f"{100 * largest:.1f} % (at {at:.0f}°), which σ now includes; run with ms_correction auto or on",
        ))
    return report.model_copy(update={"ms_fraction": worst if math.isfinite(worst) else None})


__all__ = ["BIAS_SIGMA", "BIAS_TOLERANCE", "PREDICTION_PHOTONS", "account_uncorrected", "predicted_bias"]
