"""The diffusing screen's angular response T(θ) from a reference suspension of known phase function.

The extraction's forward model with the other unknown: the radial profile of channel c is

    y_c(r_i) = s_c · [ Σ_j K_ij(σt, L, beam) · p_c(θ_j) · T(θ_j)  +  E_ms,c(r_i; p_c, T) / σs ]

with K the exact single-scattering kernel on hat-function nodes θ_j (the extraction's), p_c the
known phase function of the reference, s_c the unknown scale (gain × beam power × σs) of each
channel and E_ms the multiple scattering traced by the photon engine (optional).  T is one smooth
function shared by every channel: a polynomial in sin²θ (even in θ, so T′(0) = 0), with T(0) = 1
by construction.  No bin sees T below the smallest measured angle (a bin at θ0 = atan(r/L) collects
light from θ0 up), so the halo alone cannot tell the level of T from s_c; the unscattered spot can:
where a frame of the bracket recorded it unsaturated, s_c = P_spot,c·e^(σt·L)·σs (its power minus the
model halo under it), and each fit holds s_c to that value within its σ.  Each degree 1…``max_degree`` is fitted by least squares; their results are
averaged with weights from the Bayesian information criterion, and the per-angle σ is the
spread of that average plus each fit's own covariance (scaled by its χ² when above 1).  So a
T that needs many terms gets them, and one that needs few is not made noisy by the others.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phasecat.schemas import (
    CHANNELS,
    Channel,
    MsCorrection,
    RigCalibration,
    ScreenResponse,
    ScreenResponseReference,
)

from .._hashing import file_sha256_or_none

__all__ = ["MIN_RANGE_DEG", "ScreenCalibration", "calibrate_screen_response", "plot_screen_response"]

#: Fewest degrees of measured angles a screen-response calibration accepts.
MIN_RANGE_DEG = 10.0
#: T is reported up to the angle whose bin gets at most this fraction of its light from beyond the
#: measured range (where T is extrapolated).
REPORT_BEYOND_FRACTION = 0.2
_CH_INDEX = {c: i for i, c in enumerate(CHANNELS)}


@dataclass
class ScreenCalibration:
    """A measured T(θ) with what it rests on: the degrees' fits, the selected bins of every channel
    (``r_mm`` in mm, ``y`` and ``se`` in DN/s), the seconds per step and the beam centre (px) found."""

    response: ScreenResponse
    degrees: list[dict[str, float]] = field(default_factory=list)
    profiles: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    beam_center_px: tuple[float, float] | None = None


def _per_channel(value: float | Sequence[float] | Mapping[str, float], name: str, chans: Sequence[str]) -> dict[str, float]:
    if isinstance(value, Mapping):
        out = {c: float(value[c]) for c in chans if c in value}
        missing = [c for c in chans if c not in out]
        if missing:
            raise ValueError(f"{name} has no value for channel(s) {missing}")
    elif isinstance(value, (int, float)):
        out = {c: float(value) for c in chans}
    else:
        vals = [float(v) for v in value]
        if len(vals) == 1:
            vals = vals * 3
        if len(vals) != 3:
            raise ValueError(f"{name} needs one value or three (R,G,B), got {len(vals)}")
        out = {c: vals[_CH_INDEX[c]] for c in chans}
    for c, v in out.items():
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name}[{c}] must be a finite value ≥ 0 mm⁻¹, got {v!r}")
    return out


def _phase_model(phase: Any, channel: str) -> tuple[Any, str]:
    """A valid phase function (∫p dω = 1, p ≥ 0, finite) for ``channel``, with its spec text."""
    from phasecat.pipelines.phase import coerce_phase
    from phasecat.schemas import sphere_integral

    try:
        model = coerce_phase(phase, channel)
    except (ValueError, OSError) as exc:
        raise ValueError(f"--phase {phase!r} is not a valid phase function: {exc}") from exc
    text = phase if isinstance(phase, str) else str(getattr(model, "spec", lambda: type(model).__name__)())
    th = np.linspace(0.0, math.pi, 20001)
    try:
        p = np.asarray(model.pdf(th), np.float64)
    except Exception as exc:  # noqa: BLE001 - any failure of a user model is a bad phase function
        raise ValueError(f"--phase {text!r} is not a valid phase function: cannot evaluate it ({exc})") from exc
    if not np.all(np.isfinite(p)) or np.any(p < 0):
        raise ValueError(f"--phase {text!r} is not a valid phase function: negative or non-finite values")
    norm = float(sphere_integral(th, p))
    if not abs(norm - 1.0) < 0.02:
        raise ValueError(f"--phase {text!r} is not a valid phase function: ∫p dω = {norm:.4g}, not 1")
    return model, text



def _profiles(
    frames: Sequence[Any], calibration: RigCalibration, chans: list[str], *, dark: Any, flat: Any,
    exposure_times_s: Sequence[float] | None, radial_bin_mm: float | None, roi_radius_mm: float | None,
) -> tuple[dict[str, Any], float, float, float, tuple[float, float], Any]:
    """The extraction's own front end (:func:`phasecat.pipelines.extract.frontend.front_end`): decode,
    centre, merge, bin on the calibrated screen positions, the spot, select.

    No saturation margin; the bins keep their own noise (the extraction's centre-error and spot-noise
    terms are not part of this fit).  Returns (selection per channel, bin width in mm, r_max in mm,
    beam radius used in mm, beam centre in px, the front end itself)."""
    from phasecat.pipelines.extract.frames import decode
    from phasecat.pipelines.extract.frontend import CH_INDEX, core_radius, front_end, select_bins

    decoded = decode(frames, channels=chans, exposure_times_s=exposure_times_s, role="reference frame")
    dark_f = decode([dark], channels=chans, role="dark frame")[0] if dark is not None else None
    flat_f = decode([flat], channels=chans, role="flat field")[0] if flat is not None else None
    fe = front_end(decoded, calibration, channels=chans, margin=0.0, dark=dark_f, flat=flat_f,
                   roi_radius_mm=roi_radius_mm, radial_bin_mm=radial_bin_mm)
    r_core = core_radius(fe)
    sels = {c: select_bins(fe.profiles[CH_INDEX[c]], r_core_min=r_core, r_max=fe.r_max_mm, spot_mm=fe.spot_mm)
            for c in chans}
    return sels, fe.bin_mm, fe.r_max_mm, float(fe.calibration.beam_radius_mm), fe.center, fe


def _beam_scales(fe: Any, chans: list[str], models: Mapping[str, tuple[Any, str]], *, st: Mapping[str, float],
                 ss: Mapping[str, float], L: float, beam_r: float) -> list[tuple[float, float] | None]:
    """Per channel, (ln s_c, relative σ) from the unscattered spot, or None where it is saturated.

    s_c = σs·e^(σt·L)·(P − s_c·H): P the spot's summed power, H the model halo under it per unit s_c
    (the reference's p through the single-scattering kernel of the spot's bins, T = 1 there); solved
    for s_c, with the spot's noise and a fifth of the halo term as its σ (as the extraction's beam
    normalisation)."""
    from phasecat.pipelines.extract.frontend import CH_INDEX
    from phasecat.pipelines.extract.kernel import annulus_kernel
    from phasecat.pipelines.extract.normalisation import spot_power

    out: list[tuple[float, float] | None] = []
    for c in chans:
        prof = fe.profiles[CH_INDEX[c]]
        bare = spot_power(prof, fe.spot_mm, None)
        n_in = int(np.searchsorted(prof.edges_mm, fe.spot_mm + 1e-9))
        if bare is None or n_in < 1:
            out.append(None)
            continue
        nodes = np.linspace(0.0, math.pi / 2, 721)
        K = annulus_kernel(prof.edges_mm[: n_in + 1], nodes, depth_mm=L, sigma_t=st[c], beam_radius_mm=beam_r)
        halo = np.zeros(prof.mean.size)
        halo[:n_in] = K @ np.asarray(models[c][0].pdf(nodes), np.float64)
        net = spot_power(prof, fe.spot_mm, halo)
        h = bare[0] - net[0] if net is not None else 0.0  # Σ (halo per unit s)·area over the spot
        f = ss[c] * math.exp(st[c] * L)
        s_c = f * bare[0] / (1.0 + f * h)
        if not s_c > 0:
            out.append(None)
            continue
        rel = math.hypot(bare[1] / bare[0], 0.2 * s_c * h / bare[0])
        out.append((math.log(s_c), rel))
    return out


def _design(
    sel: Any, model: Any, *, depth_mm: float, sigma_t: float, beam_radius_mm: float, degree: int,
) -> tuple[np.ndarray, np.ndarray]:
    """(M, nodes): y ≈ s·M @ [1, a1 … a_d] with T = Σ a_k sin^{2k}θ, single scattering."""
    from phasecat.pipelines.extract.coverage import output_grid
    from phasecat.pipelines.extract.estimators import kernel_for_bins, node_grid

    th_min = math.atan2(float(sel.lo[0]), depth_mm)
    nodes = node_grid(th_min, output_grid(721))
    K = kernel_for_bins(sel.lo, sel.hi, nodes, depth_mm=depth_mm, sigma_t=sigma_t, beam_radius_mm=beam_radius_mm)
    p = np.asarray(model.pdf(nodes), np.float64)
    s2 = np.sin(nodes) ** 2
    B = np.stack([s2**k for k in range(degree + 1)], axis=1)
    return (K * p[None, :]) @ B, nodes


def _fraction_beyond(sel: Any, model: Any, nodes: np.ndarray, theta_max: float, *, depth_mm: float,
                     sigma_t: float, beam_radius_mm: float) -> np.ndarray:
    """Per bin, the fraction of its single-scattering signal (T = 1) scattered beyond ``theta_max``."""
    from phasecat.pipelines.extract.estimators import kernel_for_bins

    K = kernel_for_bins(sel.lo, sel.hi, nodes, depth_mm=depth_mm, sigma_t=sigma_t, beam_radius_mm=beam_radius_mm)
    kp = K * np.asarray(model.pdf(nodes), np.float64)[None, :]
    tot = np.maximum(kp.sum(axis=1), 1e-300)
    return np.asarray(kp[:, nodes > theta_max].sum(axis=1) / tot)


@dataclass
class _DegreeFit:
    degree: int
    scales: np.ndarray  # s per channel
    a: np.ndarray  # a1 … a_d
    cov: np.ndarray  # of a
    chi2: float
    dof: int
    bic: float


#: per channel, the scale s_c the unscattered spot gives (ln s_c, its relative σ), or None
Prior = Sequence[tuple[float, float] | None]


def _fit_degree(
    blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], degree: int, prior: Prior = (),
) -> _DegreeFit:
    """Blocks per channel: (M (n, D+1) of the largest degree, offset (n,) from E_ms/σs, y, se); ``prior``
    holds each channel's scale to the beam's value within its σ."""
    from scipy.optimize import least_squares

    nc = len(blocks)
    d = degree

    def model(par: np.ndarray) -> list[np.ndarray]:
        a = np.concatenate([[1.0], par[nc:]])
        return [math.exp(par[i]) * (M[:, : d + 1] @ a + off) for i, (M, off, _, _) in enumerate(blocks)]

    held = [(i, pr) for i, pr in enumerate(prior) if pr is not None]

    def resid(par: np.ndarray) -> np.ndarray:
        data = [(y - m) / se for m, (_, _, y, se) in zip(model(par), blocks, strict=True)]
        return np.concatenate([*data, np.array([(par[i] - ln_s) / rel for i, (ln_s, rel) in held])])

    # start: T = 1, each scale by linear least squares
    s0 = []
    for M, off, y, se in blocks:
        f = M[:, 0] + off
        w = 1.0 / se**2
        s0.append(max(float(np.sum(w * f * y) / np.sum(w * f * f)), 1e-300))
    par0 = np.concatenate([np.log(s0), np.zeros(d)])
    res = least_squares(resid, par0, method="lm", x_scale="jac", xtol=1e-12, ftol=1e-12, max_nfev=5000)
    J = res.jac
    n = res.fun.size
    chi2 = float(np.sum(res.fun**2))
    dof = max(n - par0.size, 1)
    cov_full = np.linalg.pinv(J.T @ J) * max(1.0, chi2 / dof)
    bic = chi2 + par0.size * math.log(n)
    return _DegreeFit(d, np.exp(res.x[:nc]), res.x[nc:], cov_full[nc:, nc:], chi2, dof, bic)


def _evaluate(fit: _DegreeFit, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s2 = np.sin(theta) ** 2
    B = np.stack([s2**k for k in range(1, fit.degree + 1)], axis=1) if fit.degree else np.zeros((theta.size, 0))
    t = 1.0 + B @ fit.a
    var = np.einsum("ij,jk,ik->i", B, fit.cov, B) if fit.degree else np.zeros(theta.size)
    return t, np.sqrt(np.maximum(var, 0.0))


def _inputs(
    channels: Sequence[str], calibration: RigCalibration, depth_mm: float | None, phase: Any,
    sigma_t: float | Sequence[float] | Mapping[str, float], sigma_s: float | Sequence[float] | Mapping[str, float],
) -> tuple[list[str], float, dict[str, tuple[Any, str]], dict[str, float], dict[str, float]]:
    """Checked arguments: (channels, depth L in mm, phase model and spec per channel, σt, σs in mm⁻¹)."""
    chans = [str(getattr(c, "value", c)) for c in channels]
    if not chans or any(c not in _CH_INDEX for c in chans):
        raise ValueError(f"channels must be among R, G, B, got {list(channels)!r}")
    L = float(calibration.depth_mm if depth_mm is None else depth_mm)
    if not (math.isfinite(L) and L > 0):
        raise ValueError(f"depth_mm must be positive, got {depth_mm!r}")
    models = {c: _phase_model(phase, c) for c in chans}
    st = _per_channel(sigma_t, "sigma_t", chans)
    ss = _per_channel(sigma_s, "sigma_s", chans)
    for c in chans:
        if ss[c] <= 0:
            raise ValueError(f"sigma_s[{c}] must be > 0 mm⁻¹: a reference that does not scatter shows no halo")
        if ss[c] > st[c] * (1 + 1e-12):
            raise ValueError(f"sigma_s[{c}] = {ss[c]!r} exceeds sigma_t = {st[c]!r} mm⁻¹ (albedo > 1)")
    return chans, L, models, st, ss


def _measured_range(sels: Mapping[str, Any], L: float, min_range_deg: float) -> tuple[float, float]:
    """(θ_lo, θ_hi) in rad that every channel's bins cover; refuses too narrow a range or too few bins."""
    for c, sel in sels.items():
        if sel.y.size == 0:
            raise ValueError(f"channel {c}: no usable radial bins (saturated halo or too small a region)")
    th_lo = max(math.atan2(float(s.lo[0]), L) for s in sels.values())
    th_hi = min(math.atan2(float(s.hi[-1]), L) for s in sels.values())
    span = math.degrees(th_hi - th_lo)
    if span < min_range_deg:
        raise ValueError(
            f"the reference frames cover only {span:.1f}° of measured angles ({math.degrees(th_lo):.1f}°–"
            f"{math.degrees(th_hi):.1f}°); a screen-response calibration needs at least {min_range_deg:g}°: "
            "use a larger field of view or a deeper reference"
        )
    for c, sel in sels.items():
        if sel.y.size < 10:
            raise ValueError(f"channel {c}: only {sel.y.size} usable radial bins (saturated halo or too small a region)")
    return th_lo, th_hi


def _fit_all(
    blocks_full: Mapping[str, tuple[np.ndarray, np.ndarray]], sels: Mapping[str, Any], chans: list[str],
    offsets: Mapping[str, np.ndarray], extra_se: Mapping[str, np.ndarray], scales: list[float], max_degree: int,
    prior: Prior = (),
) -> list[_DegreeFit]:
    """Every degree 1…``max_degree`` fitted to all channels, with the traced E_ms/σs ``offsets`` and
    their noise ``extra_se`` (× each channel's scale) in the model."""
    blocks = []
    for i, c in enumerate(chans):
        scale = scales[i] if scales else 0.0
        blocks.append((blocks_full[c][0], offsets[c], sels[c].y, np.hypot(sels[c].se, scale * extra_se[c])))
    return [_fit_degree(blocks, d, prior) for d in range(1, int(max_degree) + 1)]


def _fit_with_ms(
    blocks_full: Mapping[str, tuple[np.ndarray, np.ndarray]], sels: Mapping[str, Any], chans: list[str], *,
    models: Mapping[str, tuple[Any, str]], st: Mapping[str, float], ss: Mapping[str, float], cal: RigCalibration,
    beam_r: float, bin_mm: float, th_lo: float, th_hi: float, max_degree: int, ms_photons: int, ms_seed: int,
    prior: Prior = (),
    progress: Callable[[int, int], None] | None = None,
) -> list[_DegreeFit]:
    """The fits with the reference's multiple scattering traced by the photon engine, weighted by T.

    E_ms depends on T only weakly: traced with T = 1 first, then twice with the fitted T; ``progress(done,
    total)`` after each of the 3 × channels traces."""
    from phasecat.pipelines.extract.ms import simulate_ms_profile
    from phasecat.schemas import ChannelCoefficients

    offsets = {c: np.zeros(sels[c].y.size) for c in chans}
    extra_se = {c: np.zeros(sels[c].y.size) for c in chans}  # the tracer's own noise, in units of y / s
    scales: list[float] = []
    grid90 = np.linspace(0.0, math.pi / 2, 91)
    tab = np.ones(grid90.size)
    fits: list[_DegreeFit] = []
    if progress is not None:
        progress(0, 3 * len(chans))
    for _round in range(3):
        resp = ScreenResponse(theta=grid90.tolist(), values=np.clip(tab, 0.0, None).tolist(), sigma=[0.0] * 91,
                              theta_min=th_lo, theta_max=th_hi)
        for c in chans:
            sel = sels[c]
            n_edges = int(round(float(sel.hi[-1]) / bin_mm))
            edges = np.arange(n_edges + 1) * bin_mm
            th = np.linspace(0.0, math.pi, 4001)
            e_ms, e_err = simulate_ms_profile(
                th, np.asarray(models[c][0].pdf(th), float), channel=c,
                coef=ChannelCoefficients(sigma_t=st[c], sigma_s=ss[c]),
                calibration=cal.model_copy(update={"beam_radius_mm": beam_r, "screen_response": resp}),
                edges_mm=edges, photons=int(ms_photons), seed=int(ms_seed),
            )
            idx = np.clip(np.rint(sel.lo / bin_mm).astype(int), 0, e_ms.size - 1)
            offsets[c] = e_ms[idx] / ss[c]
            extra_se[c] = e_err[idx] / ss[c]
            if progress is not None:
                progress(_round * len(chans) + chans.index(c) + 1, 3 * len(chans))
        if not scales:
            scales = [float(v) for v in _fit_degree(
                [(blocks_full[c][0], offsets[c], sels[c].y, sels[c].se) for c in chans], min(2, max_degree),
                prior).scales]
        fits = _fit_all(blocks_full, sels, chans, offsets, extra_se, scales, max_degree, prior)
        tab = _tracer_table(fits, grid90, th_lo, th_hi)
    return fits


def _tracer_table(fits: list[_DegreeFit], grid: np.ndarray, th_lo: float, th_hi: float) -> np.ndarray:
    """T on ``grid`` for weighting the traced multiple scattering, which reaches the screen at every
    incidence angle: the fit within the measured range, beyond it the chord's straight line in sin²θ
    from the range's ends (the lowest-order continuation; a high degree's own continuation runs wild)."""
    t = _averaged(fits, grid)[0]
    ends = _averaged(fits, np.array([th_lo, th_hi]))[0]
    x, x_lo, x_hi = np.sin(grid) ** 2, math.sin(th_lo) ** 2, math.sin(th_hi) ** 2
    slope = (ends[1] - ends[0]) / (x_hi - x_lo) if x_hi > x_lo else 0.0
    return np.clip(np.where(grid <= th_hi, t, ends[1] + slope * (x - x_hi)), 0.0, None)


def _reported_to(
    blocks_full: Mapping[str, tuple[np.ndarray, np.ndarray]], sels: Mapping[str, Any], chans: list[str], *,
    models: Mapping[str, tuple[Any, str]], st: Mapping[str, float], L: float, beam_r: float, th_lo: float,
    th_hi: float, min_range_deg: float,
) -> float:
    """The largest angle (rad) T is reported to.

    A bin at θ0 = atan(r/L) collects light from θ0 to 90°: near the end of the measured range much of
    it comes from angles beyond, where T is only extrapolated.  T is reported up to the last bin that
    gets at most REPORT_BEYOND_FRACTION of its (single-scattering) signal from beyond the range."""
    th_rep = th_hi
    for c in chans:
        _, nodes = blocks_full[c]
        th0 = np.arctan2(sels[c].lo, L)
        beyond = _fraction_beyond(sels[c], models[c][0], nodes, th_hi, depth_mm=L, sigma_t=st[c], beam_radius_mm=beam_r)
        ok = th0[beyond <= REPORT_BEYOND_FRACTION]
        th_rep = min(th_rep, float(ok.max()) if ok.size else th_lo)
    if math.degrees(th_rep - th_lo) < min_range_deg:
        raise ValueError(
            f"the reference frames determine T(θ) only over {math.degrees(th_rep - th_lo):.1f}° "
            f"({math.degrees(th_lo):.1f}°–{math.degrees(th_rep):.1f}°); a screen-response calibration needs at "
            f"least {min_range_deg:g}° of measured angles"
        )
    return th_rep


def calibrate_screen_response(
    frames: Sequence[Any],
    *,
    calibration: RigCalibration,
    phase: Any,
    sigma_t: float | Sequence[float] | Mapping[str, float],
    sigma_s: float | Sequence[float] | Mapping[str, float],
    depth_mm: float | None = None,
    channels: Sequence[str] = CHANNELS,
    dark: Any = None,
    flat: Any = None,
    exposure_times_s: Sequence[float] | None = None,
    ms_correction: MsCorrection | str = MsCorrection.AUTO,
    max_degree: int = 6,
    n_theta: int = 61,
    radial_bin_mm: float | None = None,
    roi_radius_mm: float | None = None,
    min_range_deg: float = MIN_RANGE_DEG,
    ms_photons: int = 16_000_000,
    ms_seed: int = 7,
    progress: Callable[[int, int], None] | None = None,
) -> ScreenCalibration:
    """Measure T(θ) from frames of a reference suspension of known phase function ``phase``.

    Args:
        frames: one capture of the reference (an exposure bracket when several).
        calibration: the rig (its mapping, when calibrated, places every sample).
        phase: the reference's phase function: a spec (``mie:…``, ``hg:…``, ``table:FILE``) or model.
        sigma_t, sigma_s: the reference's coefficients, mm⁻¹ (one value or R,G,B).
        depth_mm: liquid depth L, mm (default: the calibration's).
        ms_correction: "off", "on" (trace the multiple scattering of the reference with the photon
            engine, weighted by the current T, and fit with it), "auto" (on when σs·L/2 > 0.5 %).
        max_degree: largest degree in sin²θ tried.
        n_theta: samples of the stored T(θ) from 0 to the largest measured angle.
        roi_radius_mm: limit the radius used (mm).
        progress: ``progress(done, total)`` after each trace of the multiple-scattering correction.

    Raises:
        ValueError: naming the cause — an invalid phase function, bad coefficients, frames that
            cover fewer than ``min_range_deg`` of angles, or frames the extraction would refuse.
    """
    t0 = time.perf_counter()
    chans, L, models, st, ss = _inputs(channels, calibration, depth_mm, phase, sigma_t, sigma_s)
    mode = MsCorrection(ms_correction)
    if not (1 <= int(max_degree) <= 10):
        raise ValueError(f"max_degree must be 1–10, got {max_degree!r}")
    cal = calibration.model_copy(update={"depth_mm": L, "screen_response": None})
    sels, bin_mm, r_max, beam_r, center, fe = _profiles(frames, cal, chans, dark=dark, flat=flat,
                                                        exposure_times_s=exposure_times_s,
                                                        radial_bin_mm=radial_bin_mm, roi_radius_mm=roi_radius_mm)
    prior = _beam_scales(fe, chans, models, st=st, ss=ss, L=L, beam_r=beam_r)
    t1 = time.perf_counter()
    th_lo, th_hi = _measured_range(sels, L, min_range_deg)
    blocks_full: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for c in chans:
        blocks_full[c] = _design(sels[c], models[c][0], depth_mm=L, sigma_t=st[c], beam_radius_mm=beam_r,
                                 degree=int(max_degree))
    use_ms = mode == MsCorrection.ON or (mode == MsCorrection.AUTO and max(0.5 * ss[c] * L for c in chans) > 0.005)
    t_ms = 0.0
    if use_ms:
        t2 = time.perf_counter()
        fits = _fit_with_ms(blocks_full, sels, chans, models=models, st=st, ss=ss, cal=cal, beam_r=beam_r,
                            bin_mm=bin_mm, th_lo=th_lo, th_hi=th_hi, max_degree=max_degree, ms_photons=ms_photons,
                            ms_seed=ms_seed, prior=prior, progress=progress)
        t_ms = time.perf_counter() - t2
    else:
        zeros = {c: np.zeros(sels[c].y.size) for c in chans}
        fits = _fit_all(blocks_full, sels, chans, zeros, zeros, [], max_degree, prior)
    th_rep = _reported_to(blocks_full, sels, chans, models=models, st=st, L=L, beam_r=beam_r, th_lo=th_lo,
                          th_hi=th_hi, min_range_deg=min_range_deg)
    # the table runs on to the largest measured angle (the fit's continuation, which the forward model
    # of an extraction needs there); theta_max marks where the calibration itself ends
    theta_out = np.linspace(0.0, th_hi, int(n_theta))
    values, sigma, weights = _averaged(fits, theta_out)
    chosen = fits[int(np.argmax(weights))]
    degrees = [{"degree": f.degree, "chi2_reduced": f.chi2 / f.dof, "bic": f.bic, "weight": float(wt)}
               for f, wt in zip(fits, weights, strict=True)]
    frame_sha = [s for s in (file_sha256_or_none(f) for f in frames if isinstance(f, (str, os.PathLike))) if s]
    spec = models[chans[0]][1]
    response = ScreenResponse(
        theta=theta_out.tolist(), values=np.clip(values, 0.0, None).tolist(), sigma=sigma.tolist(),
        theta_min=float(th_lo), theta_max=float(th_rep),
        model=f"polynomial_sin2 (degrees 1–{int(max_degree)}, BIC-weighted; most weight on {chosen.degree})",
        chi2_reduced=float(chosen.chi2 / chosen.dof), channels=[Channel(c) for c in chans],
        reference=ScreenResponseReference(
            phase=spec, depth_mm=L, sigma_t={Channel(c): st[c] for c in chans},
            sigma_s={Channel(c): ss[c] for c in chans}, frame_sha256=frame_sha, ms_correction=bool(use_ms),
        ),
    )
    profiles = {c: {"r_mm": sels[c].r, "y": sels[c].y, "se": sels[c].se} for c in chans}
    t_end = time.perf_counter()
    timings = {"profiles": t1 - t0, "fit": t_end - t1 - t_ms, "total": t_end - t0}
    if t_ms:
        timings["ms_correction"] = t_ms
    return ScreenCalibration(response=response, degrees=degrees, profiles=profiles, timings_s=timings,
                             beam_center_px=(float(center[0]), float(center[1])))


def _averaged(fits: list[_DegreeFit], theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """BIC-weighted mean of the degrees' T(θ), σ² = Σ w (σ_d² + (T_d − T̄)²), and the weights."""
    bic = np.array([f.bic for f in fits])
    w = np.exp(-0.5 * np.clip(bic - bic.min(), 0.0, 700.0))
    w /= w.sum()
    ev = [_evaluate(f, theta) for f in fits]
    mean = np.sum([wi * t for wi, (t, _) in zip(w, ev, strict=True)], axis=0)
    var = np.sum([wi * (s**2 + (t - mean) ** 2) for wi, (t, s) in zip(w, ev, strict=True)], axis=0)
    return mean, np.sqrt(var), w


def plot_screen_response(
    response: ScreenResponse, path: str | os.PathLike[str], *, truth: Any = None, title: str | None = None,
) -> None:
    """T(θ) with its 1σ and 2σ bands over the calibrated range (and ``truth`` θ → T, if given)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    th = np.asarray(response.theta)
    t = np.asarray(response.values)
    s = np.asarray(response.sigma)
    deg = np.degrees(th)
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    ax.fill_between(deg, t - 2 * s, t + 2 * s, color="C0", alpha=0.15, lw=0, label="2σ")
    ax.fill_between(deg, t - s, t + s, color="C0", alpha=0.3, lw=0, label="1σ")
    ax.plot(deg, t, color="C0", label="measured T(θ)")
    if truth is not None:
        ax.plot(deg, np.asarray(truth(th)), "k--", lw=1, label="truth")
    ax.axvspan(0, math.degrees(response.theta_min), color="0.9", lw=0, label="below the measured range")
    ax.set_xlabel("incidence angle θ (°)")
    ax.set_ylabel("T(θ) / T(0)")
    ref = response.reference.phase if response.reference else "?"
    ax.set_title(title or f"screen response from reference {ref}", fontsize=9)
    ax.set_xlim(0, deg[-1])
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(Path(path), dpi=110)
    plt.close(fig)
