"""Quality flags: what a user must know before trusting a channel's curve."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from phasecat.schemas import (
    Channel,
    ChannelCoefficients,
    ChannelDiagnostics,
    MsCorrectionReport,
    PhaseFunctionTable,
    QualityFlag,
)

from .coverage import measured_share

#: Below this many measured output angles (or 5° of range) a curve is mostly extrapolation.
MIN_MEASURED_ANGLES = 10
MIN_MEASURED_RANGE_RAD = math.radians(5.0)
#: Median per-bin signal-to-noise ratio under which a channel is flagged.
LOW_SNR = 5.0
#: σt·L above which single scattering alone is not trusted, and above which the correction may fail.
THICK_UNCORRECTED = 0.1
THICK_CORRECTED = 2.0
#: Relative 1σ of the normalisation above which the level of p is flagged: warning, then error.
SCALE_WARN = 0.15
SCALE_ERROR = 0.5
#: Above this fraction of the fitted bins without one recorded path of order ≥ 2, the multiple-scattering
#: model is not sampled: it reads E_ms = 0 ± 0 there.
MS_EMPTY_BINS_MAX = 0.5


def sync_measured(table: PhaseFunctionTable, diag: ChannelDiagnostics) -> None:
    """Set ``diag``'s measured range (count, θ_min, θ_max, mass and part of g on data) from ``table``'s
    ``measured`` mask.  A step that narrows the mask after the estimate (the multiple-scattering fit
    ending the range before a value ≤ 0) must call it: the flags read the range from ``diag``, and a
    range cut to a handful of angles otherwise passes as the wide one it was."""
    m = np.asarray(table.measured, bool)
    if not m.any():
        return
    th = table.theta_array()
    diag.n_measured = int(m.sum())
    diag.theta_min = float(th[m][0])
    diag.theta_max = float(th[m][-1])
    mass, gm = measured_share(th, np.clip(table.values_array(), 0.0, None), m)
    diag.mass_measured = float(max(mass, 0.0))
    diag.g_measured = float(gm)


def ms_sampling_flag(ch: str, paths_per_bin: np.ndarray) -> QualityFlag | None:
    """A warning when the final multiple-scattering model has no path in most fitted bins
    (``paths_per_bin``: paths of order ≥ 2 recorded per selected bin).

    Such a bin's E_ms and its batch-means standard error both read 0, so the fit takes the model as exact
    there and σ holds none of its Monte Carlo error.  HG 0.99 at σt·L = 0.1 with 20 000 photons came out
    converged and otherwise unflagged with p 1.5–2× the truth at up to 9σ; HG 0.9 at σt·L = 0.01 (7 paths
    at the default count, E_ms far below the noise) came out right.  Nothing in the data tells the two
    apart, hence a warning, not an error: the curve may be right, its σ is not to be relied on."""
    counts = np.asarray(paths_per_bin)
    empty = float(np.mean(counts == 0)) if counts.size else 1.0
    if empty <= MS_EMPTY_BINS_MAX:
        return None
    return QualityFlag(
        code="ms_undersampled", channel=Channel(ch), severity="warning",
        message=f"the multiple-scattering model rests on {int(counts.sum())} photon paths in the fitted bins, none "
        f"in {100 * empty:.0f} % of them, where E_ms and its Monte Carlo noise read 0: σ does not hold the "
        "model's error; raise ms_photons (or use ms_correction=off where E_ms is below the noise)",
    )


#: A beam–sphere disagreement beyond this many of its σ is a warning.
DISAGREEMENT_SIGMAS = 2.0


def _disagreement_flags(c: Channel, diag: ChannelDiagnostics) -> list[QualityFlag]:
    """Beam and sphere normalisations that disagree beyond twice their combined σ: a warning (beyond 1σ,
    a third of correct extractions would raise it); a disagreement within that but above 10 %: a note."""
    d, s = diag.normalisation_disagreement, diag.normalisation_disagreement_sigma
    if d is None:
        return []
    if s is not None and abs(d) > DISAGREEMENT_SIGMAS * s:
        return [QualityFlag(
            code="normalisation_disagreement", channel=c, severity="warning",
            message=f"beam and sphere normalisations differ by {100 * d:+.1f} % ± {100 * s:.1f} % (1σ), "
            f"{abs(d) / s:.1f}σ: the level of p, or the coefficients σt, σs it rests on, is off by more than "
            "its uncertainty; check σs, the beam radius and the exposure of the unscattered spot",
        )]
    if abs(d) > 0.1:
        within = "" if s is None else f" ± {100 * s:.1f} % (1σ), within twice its uncertainty"
        return [QualityFlag(code="normalisation_disagreement", channel=c, severity="info",
                            message=f"beam and sphere normalisations differ by {100 * d:+.1f} %{within}")]
    return []


def channel_flags(
    ch: str,
    diag: ChannelDiagnostics,
    sel: Any,
    *,
    coef: ChannelCoefficients | None,
    depth_mm: float,
    ms: MsCorrectionReport | None,
    spot_mm: float,
    scale_rel_std: float | None = None,
) -> list[QualityFlag]:
    c = Channel(ch)
    out: list[QualityFlag] = []
    span = diag.theta_max - diag.theta_min
    if diag.n_measured < MIN_MEASURED_ANGLES or span < MIN_MEASURED_RANGE_RAD:
        out.append(QualityFlag(
            code="few_measured_angles", channel=c, severity="warning",
            message=f"only {diag.n_measured} measured angles over {math.degrees(span):.1f}°; "
            "the rest is a fitted model",
        ))
    if diag.snr_median is not None and diag.snr_median < LOW_SNR:
        out.append(QualityFlag(
            code="low_snr", channel=c, severity="warning",
            message=f"median per-bin SNR {diag.snr_median:.2g} < {LOW_SNR:g}",
        ))
    if sel is not None and sel.halo_saturated_to > spot_mm * 1.5:
        out.append(QualityFlag(
            code="halo_saturated", channel=c, severity="warning",
            message=f"saturated samples out to r = {sel.halo_saturated_to:.3g} mm (spot {spot_mm:.3g} mm): "
            f"angles below {math.degrees(math.atan2(sel.halo_saturated_to, depth_mm)):.2f}° are not measured; "
            "add a shorter exposure to the bracket",
        ))
    if coef is None:
        out.append(QualityFlag(
            code="coefficients_unknown", channel=c, severity="info",
            message="σt, σs unknown: slant attenuation neglected, no multiple-scattering correction, "
            "no absolute scale from the beam",
        ))
    elif coef.sigma_s <= 0:
        out.append(QualityFlag(
            code="no_scattering", channel=c, severity="error",
            message=f"σs = {coef.sigma_s:g} mm⁻¹ (σt = {coef.sigma_t:g} mm⁻¹) was given: a medium that does not "
            "scatter makes no halo, so this curve is not its phase function (check the coefficients)",
        ))
    else:
        tau = coef.sigma_t * depth_mm
        applied = ms is not None and ms.applied
        if not applied and coef.sigma_s * depth_mm > THICK_UNCORRECTED and (ms is None or "below the noise" not in ms.reason):
            out.append(QualityFlag(
                code="optically_thick", channel=c, severity="warning",
                message=f"σs·L = {coef.sigma_s * depth_mm:.3g} without multiple-scattering correction "
                f"({ms.reason if ms else 'not attempted'})",
            ))
        elif applied and tau > THICK_CORRECTED:
            out.append(QualityFlag(
                code="optically_thick", channel=c, severity="warning",
                message=f"σt·L = {tau:.3g}: single scattering is a small part of the signal; "
                "the corrected curve rests on the simulated multiple scattering",
            ))
        if applied and ms is not None and ms.converged is False:
            steps = (f"after {ms.iterations} iterations (relative changes "
                     f"{', '.join(f'{h:.2g}' for h in ms.history)})" if ms.history else "at its first step")
            out.append(QualityFlag(
                code="ms_not_converged", channel=c, severity="error",
                message=f"multiple-scattering correction failed {steps}: {ms.reason}. Do not trust this curve; "
                "multiple scattering swamps the small-angle signal of a weakly forward or backward medium at "
                "this σs·L (dilute it further)",
            ))
    if scale_rel_std is not None and scale_rel_std > SCALE_WARN:
        beam = "normalised by the unscattered beam" in (diag.regularisation_rule or "")
        outside = 100 * (1 - diag.mass_measured) if diag.mass_measured is not None else float("nan")
        how = ("the beam normalisation's own uncertainty" if beam else
               f"the fill of the unmeasured range ({outside:.0f} % of ∫p dω), whose shape the measured "
               "angles do not decide; record the unscattered spot unsaturated (a shorter exposure) for the "
               "beam normalisation")
        out.append(QualityFlag(
            code="normalisation_uncertain", channel=c,
            severity="error" if scale_rel_std > SCALE_ERROR else "warning",
            message=f"the level of p is uncertain by ±{100 * scale_rel_std:.0f} % (1σ): it rests on {how}",
        ))
    out += _disagreement_flags(c, diag)
    return out
