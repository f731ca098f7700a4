"""Whether a channel needs the multiple-scattering correction: the expected E_ms/E1 against the noise."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from phasecat.schemas import ChannelCoefficients, MsCorrection, MsCorrectionReport


def expected_ms_fraction(coef: ChannelCoefficients, depth_mm: float, g: float | None) -> float:
    """E_ms/E1 expected from σt·L, the albedo and g.

    The tracer's own estimate for an HG of that g: the orders beyond the first repeat with the chance
    that a once-scattered photon interacts again (``phasecat.pipelines.photon.analytic``).

    Parameters
    ----------
    coef : ChannelCoefficients
        σt and σs, mm⁻¹.
    depth_mm : float
        Liquid depth L, mm.
    g : float or None
        Mean cosine of the phase function (0.9 when unknown).

    Returns
    -------
    float
        The expected ratio of multiply to singly scattered light on the screen (0 without scattering).
    """
    from phasecat.pipelines.phase import HenyeyGreenstein
    from phasecat.pipelines.photon import Medium, multiple_scattering_ratio

    gg = 0.9 if g is None or not math.isfinite(g) else float(min(max(g, -0.95), 0.995))
    st = float(coef.sigma_t)
    ss = float(min(coef.sigma_s, st))
    if not (st > 0 and ss > 0):
        return 0.0
    return float(multiple_scattering_ratio(Medium("G", st, ss, HenyeyGreenstein(gg)), float(depth_mm)))


def ms_decision(
    mode: MsCorrection, coef: ChannelCoefficients | None, depth_mm: float, outcome: Any, sel: Any,
) -> MsCorrectionReport | None:
    """Whether to run the multiple-scattering correction, and why (or why not).

    Parameters
    ----------
    mode : MsCorrection
        The requested mode: off, on, or auto (on when E_ms/E1 is not far below the noise).
    coef : ChannelCoefficients or None
        σt and σs of the channel, mm⁻¹, when known.
    depth_mm : float
        Liquid depth L, mm.
    outcome : ChannelOutcome or None
        The uncorrected estimate (its g), None when none came out.
    sel : Selection
        The channel's selected bins (their relative noise).

    Returns
    -------
    MsCorrectionReport
        ``applied`` says whether to correct, ``reason`` why.

    Raises
    ------
    ValueError
        For ``mode`` on without σt and σs, or without the photon tracer.
    """
    if mode == MsCorrection.OFF:
        return MsCorrectionReport(applied=False, reason="ms_correction=off")
    if coef is None or coef.sigma_s <= 0:
        if mode == MsCorrection.ON:
            raise ValueError("ms_correction=on needs sigma_t and sigma_s (coefficients or a reference frame)")
        return MsCorrectionReport(applied=False, reason="sigma_t/sigma_s unknown: cannot simulate E_ms")
    tau_s = coef.sigma_s * depth_mm
    # E_ms/E1 from σt·L, the albedo and g (expected_ms_fraction); compare to the per-bin relative
    # noise of the profile
    est_fraction = expected_ms_fraction(coef, depth_mm, outcome.table.g if outcome is not None else None)
    rel_noise = float(np.median(sel.se / np.maximum(np.abs(sel.y), 1e-300)))
    rel_noise_angle = rel_noise / math.sqrt(max(sel.y.size / 50.0, 1.0))
    if mode == MsCorrection.AUTO and est_fraction < 0.3 * rel_noise_angle:
        return MsCorrectionReport(
            applied=False,
            reason=f"expected E_ms/E1 (from σt·L, albedo, g) {est_fraction:.2g} is below the noise "
            f"({rel_noise_angle:.2g})",
            ms_fraction=est_fraction,
        )
    try:
        from phasecat.pipelines import photon  # noqa: F401
    except ImportError as exc:
        if mode == MsCorrection.ON:
            raise ValueError(f"ms_correction=on but the photon tracer is unavailable: {exc}") from exc
        return MsCorrectionReport(applied=False, reason=f"photon tracer unavailable: {exc}", ms_fraction=est_fraction)
    return MsCorrectionReport(applied=True, reason=f"σs·L = {tau_s:.3g}: E_ms/E1 ≈ {est_fraction:.2g}", ms_fraction=est_fraction)
