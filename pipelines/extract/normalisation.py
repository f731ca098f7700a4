"""The absolute scale of a channel: the unscattered spot's power (minus the halo under it), the beam
normalisation that may replace the sphere normalisation, coefficients from a clear-water reference
frame, and the last guard of ∫p dω = 1."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from phasecat.schemas import ChannelCoefficients, QualityFlag, RigCalibration
from phasecat.schemas.phase import NORMALIZATION_RTOL, sphere_integral

from .binning import RadialProfile
from .coverage import edge_distance, mean_cosine, sphere_weights
from .estimate import ChannelOutcome, share
from .frontend import CH_INDEX, screen_response
from .kernel import annulus_kernel

#: Spot levels come from the samples within this fraction of the beam radius (a measured radius is
#: good to a few per cent; a pixel half outside the disc would bias its channel's level).
SPOT_INNER_FRACTION = 0.95

#: Smallest factor by which the beam normalisation may rescale the fill of the unmeasured range.
MIN_FILL_SCALE = 0.05


def spot_power(prof: RadialProfile, spot_mm: float, halo: np.ndarray | None) -> tuple[float, float] | None:
    """Power of the unscattered spot (profile units × mm²) and its 1σ: Σ (Ē − halo)·area over r < spot."""
    inside = prof.edges_mm[1:] <= spot_mm + 1e-9
    if not inside.any() or prof.saturated[inside].sum() > 0 or np.any(prof.count[inside] == 0):
        return None
    # each sample stands for the same screen area (pitch² / share of its channel): summing samples is
    # exact for a sharp-edged spot, whatever the sub-pixel centre; annulus areas are not
    near = prof.edges_mm[1:] <= 3.0 * spot_mm + 1e-9
    per_sample = float(np.sum(prof.area_mm2[near]) / max(np.sum(prof.count[near]), 1.0))
    area = prof.count[inside] * per_sample
    tot = float(np.sum(prof.mean[inside] * area))
    if prof.model_var_sum is not None:
        # shot + read noise of the summed samples (the bins' scatter also holds the spot's edge)
        var = float(np.sum(prof.model_var_sum[inside])) * per_sample**2
    else:
        var = float(np.sum((prof.stderr[inside] * area) ** 2))
    if halo is not None:
        hsum = float(np.sum(halo[inside] * area))
        tot -= hsum
        var += (0.2 * hsum) ** 2  # the halo under the spot rests on the extrapolated forward peak
    if not tot > 0:
        return None
    return tot, math.sqrt(var)


def halo_under_spot(
    outcome: ChannelOutcome, prof: RadialProfile, *, sigma_t: float, spot_mm: float, depth_mm: float,
    calibration: RigCalibration,
) -> np.ndarray | None:
    """Model single-scattering halo (profile units) in the bins inside the spot, from the filled estimate."""
    table = outcome.table
    theta = table.theta_array()
    nodes = theta[theta <= math.pi / 2 + 1e-12]
    if nodes[-1] < math.pi / 2:
        nodes = np.append(nodes, math.pi / 2)
    p = np.interp(nodes, theta, table.values_array())
    edges = prof.edges_mm
    n_in = int(np.searchsorted(edges, spot_mm + 1e-9))
    if n_in < 1:
        return None
    K = annulus_kernel(edges[: n_in + 1], nodes, depth_mm=depth_mm, sigma_t=sigma_t,
                       beam_radius_mm=float(calibration.beam_radius_mm),
                       screen_response=screen_response(calibration))
    halo = np.zeros(prof.mean.size)
    halo[:n_in] = K @ p * outcome.raw_scale_norm
    return halo


def joint_spot_powers(
    items: Sequence[tuple[str, ChannelOutcome, RadialProfile, ChannelCoefficients | None]],
    levels: Mapping[int, tuple[float, float, int]],
    *,
    spot_mm: float,
    depth_mm: float,
    calibration: RigCalibration,
) -> dict[str, tuple[float, float]]:
    """Spot power (profile units × mm²) and 1σ of every channel from the spot shape of all samples.

    Each channel alone sums its own samples (:func:`spot_power`); a sparse channel then depends on
    which of its lattice points the spot's edge covers.  All channels see one spot shape, each at its
    own level q_c (mean of the samples well inside the spot, :func:`channel_levels`), so
    T = Σ_c Σ_samples (v − halo)/q_c counts the spot in samples of the full mosaic and
    P_c = q_c·T·(area per sample).  Needs R, G and B (which tile the screen) with their levels;
    otherwise every channel keeps its own sum.
    """
    own: dict[str, tuple[float, float]] = {}
    parts: dict[str, tuple[float, float, float, RadialProfile]] = {}  # S_c, q_c, σ_q, profile
    for ch, outcome, prof, coef in items:
        if coef is None or coef.sigma_s <= 0:
            continue
        halo = halo_under_spot(outcome, prof, sigma_t=coef.sigma_t, spot_mm=spot_mm, depth_mm=depth_mm,
                                calibration=calibration)
        sp = spot_power(prof, spot_mm, halo)
        if sp is None:
            continue
        own[ch] = sp
        lev = levels.get(CH_INDEX[ch])
        if lev is None or halo is None:
            continue
        inside = prof.edges_mm[1:] <= spot_mm + 1e-9
        s_c = float(np.sum((prof.mean[inside] - halo[inside]) * prof.count[inside]))
        q_c = lev[0] - float(halo[0])
        if s_c > 0 and q_c > 0:
            parts[ch] = (s_c, q_c, lev[1], prof)
    if set(parts) != {"R", "G", "B"}:
        return own
    t_sum = sum(s / q for s, q, _, _ in parts.values())
    near_area = [float(np.sum(p.area_mm2[p.edges_mm[1:] <= 3.0 * spot_mm + 1e-9])) for *_, p in parts.values()]
    near_count = sum(float(np.sum(p.count[p.edges_mm[1:] <= 3.0 * spot_mm + 1e-9])) for *_, p in parts.values())
    per_sample = near_area[0] / max(near_count, 1.0)
    # T's noise: each channel's own relative error, weighted by its share of T
    rel_t = math.sqrt(sum(((s / q) / t_sum * own[ch][1] / own[ch][0]) ** 2 for ch, (s, q, _, _) in parts.items()))
    return {
        ch: (q * t_sum * per_sample, q * t_sum * per_sample * math.hypot(sq / q, rel_t))
        for ch, (_, q, sq, _) in parts.items()
    }


def beam_normalisation(
    outcome: ChannelOutcome,
    prof: RadialProfile,
    coef: ChannelCoefficients | None,
    *,
    spot_mm: float,
    depth_mm: float,
    calibration: RigCalibration,
    mode: str = "auto",
    spot: tuple[float, float] | None = None,
) -> None:
    """Absolute scale from the unscattered spot when a bracket recorded it unsaturated; with ``mode``
    'auto' or 'beam' it replaces the sphere normalisation ('sphere': only reported).  ``spot``: the
    channel's spot power and 1σ when already measured (:func:`joint_spot_powers`)."""
    if coef is None or coef.sigma_s <= 0:
        return
    sp = spot
    if sp is None:
        halo = halo_under_spot(outcome, prof, sigma_t=coef.sigma_t, spot_mm=spot_mm, depth_mm=depth_mm,
                                calibration=calibration)
        sp = spot_power(prof, spot_mm, halo)
    if sp is None:
        return
    kP0 = sp[0] * math.exp(coef.sigma_t * depth_mm)
    beam = 1.0 / (kP0 * coef.sigma_s)
    d = outcome.diagnostics
    d.normalisation_beam = float(beam)
    if not d.normalisation_sphere:
        return
    ratio = beam / d.normalisation_sphere
    d.normalisation_disagreement = float(ratio - 1.0)
    rel_beam = math.hypot(sp[1] / sp[0], (coef.sigma_s_std or 0.0) / coef.sigma_s,
                          (coef.sigma_t_std or 0.0) * depth_mm)
    # the sphere normalisation's own σ is the level uncertainty of the curve before the beam replaces it
    d.normalisation_disagreement_sigma = float(ratio * math.hypot(rel_beam, outcome.scale_rel_std))
    if mode not in ("auto", "beam"):
        return
    # absolute scale from the beam: the measured samples need no extrapolation; the fill of the
    # unmeasured range is rescaled to complete ∫p dω = 1 (when that is physically possible)
    t = outcome.table
    theta = t.theta_array()
    p = t.values_array()
    m = np.asarray(t.measured, bool)
    w = sphere_weights(theta)
    measured_mass = float(np.sum(w[m] * p[m])) * ratio
    # the fill joins the rescaled measurement at each end (factor = ratio there) and takes the mass the
    # beam leaves it further out: factor(θ) = ratio + (far − ratio)(1 − e^(−x)), x the distance from the
    # nearest end in ln(θ + θc) over JOIN_DECAY_T.  A single factor on the whole fill would step at the ends.
    near = np.exp(-edge_distance(theta, m))  # 1 at the ends, → 0 far from them
    a_near = float(np.sum((w * p * near)[~m]))
    b_far = float(np.sum((w * p * (1.0 - near))[~m]))
    fill_scale = (1.0 - measured_mass - ratio * a_near) / b_far if b_far > 0 else math.nan
    # the fill is an extrapolation (broad when the data are noisy); only a beam scale that leaves it
    # almost nothing (or more than five times its mass) is implausible
    if not (MIN_FILL_SCALE <= fill_scale <= 5.0):
        outcome.flags.append(
            QualityFlag(
                code="normalisation_disagreement", channel=t.channel, severity="warning",
                message=f"beam normalisation puts {100 * measured_mass:.0f} % of the sphere in the measured "
                "range, which the fill cannot complete; kept the sphere normalisation",
            )
        )
        return
    sig = np.asarray(t.sigma, float)
    factor = ratio * near + fill_scale * (1.0 - near)
    new_p = np.where(m, p * ratio, p * factor)
    # The table's own integral (the schema's quadrature of the interpolant) must agree: where the beam
    # scale and the fill scale differ a lot, the step between them at the range's ends breaks the
    # normalisation of the interpolated curve; keep the sphere scale then, and say so.
    total = sphere_integral(theta, new_p)
    if abs(total - 1.0) > 0.5 * NORMALIZATION_RTOL:
        outcome.flags.append(
            QualityFlag(
                code="normalisation_disagreement", channel=t.channel, severity="warning",
                message=f"the beam scale (×{ratio:.3g} on the measured range) and the fill (×{fill_scale:.3g} far out) "
                f"leave ∫p dω = {total:.3g}; kept the sphere normalisation",
            )
        )
        return
    # measured: statistics only (the old sigma without its sphere-scale part) plus the beam's scale
    stat = np.sqrt(np.maximum(sig**2 - (p * outcome.scale_rel_std) ** 2, 0.0))
    # the fill: its own σ rescaled, and the change of its shape the beam asked for (how far its mass was off)
    # (both without the sphere normalisation's level part, which the beam's own σ replaces)
    new_sig = np.where(m, np.hypot(stat * ratio, new_p * rel_beam),
                       np.sqrt((stat * factor) ** 2 + (p * (factor - ratio)) ** 2 + (new_p * rel_beam) ** 2))
    outcome.table = t.model_copy(update={"values": new_p.tolist(), "sigma": new_sig.tolist(),
                                         "g": float(np.clip(mean_cosine(theta, new_p), -1.0, 1.0))})
    d.regularisation_rule = (d.regularisation_rule or "") + "; normalised by the unscattered beam"
    outcome.scale_rel_std = float(rel_beam)
    share(outcome.table, d)


def guard_normalisation(outcome: ChannelOutcome) -> None:
    """The last line of defence of ∫p dω = 1: a curve whose own integral drifted (a non-converged
    multiple-scattering iterate, a rescaled fill) is renormalised and carries an error flag — never a
    result that breaks its schema, never a silently rescaled one."""
    t = outcome.table
    total = sphere_integral(t.theta_array(), t.values_array())
    if not math.isfinite(total) or total <= 0 or abs(total - 1.0) <= 0.5 * NORMALIZATION_RTOL:
        return
    values = t.values_array() / total
    sigma = None if t.sigma is None else (np.asarray(t.sigma, float) / total).tolist()
    outcome.table = t.model_copy(update={"values": values.tolist(), "sigma": sigma,
                                         "g": float(np.clip(mean_cosine(t.theta_array(), values), -1.0, 1.0))})
    outcome.flags.append(QualityFlag(
        code="normalisation_inconsistent", channel=t.channel, severity="error",
        message=f"the estimate integrated to {total:.3g} over the sphere and was rescaled to 1; its level and "
        "the fill outside the measured range are not to be trusted",
    ))


def coefficients_from_reference(
    outcome: ChannelOutcome,
    prof: RadialProfile,
    ref: RadialProfile,
    *,
    sigma_t_guess: float,
    spot_mm: float,
    depth_mm: float,
    calibration: RigCalibration,
) -> ChannelCoefficients | None:
    """σt from the ratio of the unscattered spot powers (sample / clear water, the sample's halo under
    the spot removed with the estimate), σs from the estimate's scale: ∫x dω = k·P0·σs with k·P0 the
    reference spot power.  Standard deviations from the bins' noise and a 20 % halo-model error."""
    sp_ref = spot_power(ref, spot_mm, None)
    halo = halo_under_spot(outcome, prof, sigma_t=sigma_t_guess, spot_mm=spot_mm, depth_mm=depth_mm,
                            calibration=calibration)
    sp = spot_power(prof, spot_mm, halo)
    if sp_ref is None or sp is None:
        return None
    ratio = sp[0] / sp_ref[0]
    if not (0 < ratio < 1.5):
        return None
    sigma_t = max(-math.log(min(ratio, 1.0)) / depth_mm, 0.0)
    rel_t = math.hypot(sp[1] / sp[0], sp_ref[1] / sp_ref[0])
    sigma_s = outcome.raw_scale_norm / sp_ref[0]
    rel_s = math.hypot(sp_ref[1] / sp_ref[0], outcome.scale_rel_std)
    sigma_s = min(sigma_s, sigma_t)
    return ChannelCoefficients(
        sigma_t=sigma_t, sigma_s=sigma_s, sigma_t_std=rel_t / depth_mm, sigma_s_std=rel_s * sigma_s
    )
