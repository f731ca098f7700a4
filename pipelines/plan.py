"""Experiment planning for dense media: which depth, dilution and number of captures measure the
phase function out to a wanted angle.

For every candidate design (liquid depth L, dilution d, N captures of the exposure bracket) the
screen is predicted bin by bin exactly as the extraction bins it (annuli of the front end's width out
to the screen radius):

- E1, the single scattering, from the exact forward model (slant attenuation, the beam's disc);
- E_ms, every order ≥ 2, from the photon tracer with a modest photon count (smoothed over
  neighbouring annuli like the synthesiser's), its Monte Carlo noise scaled to the photon count the
  extraction's fit would end with;
- the data noise of each annulus from the sensor model of the synthesiser: gain chosen like a
  photographer (the halo just outside the spot at half of full scale at the longest exposure), shot
  noise of the photo-electrons, read noise and rounding per frame, the unclipped frames of a bracket
  merged with inverse-variance weights as the front end merges them, and the annulus's count of samples
  of the channel (G: half the pixels).

The measured range follows the extraction's own rules: the bins start past the spot, two bins and
every saturated bin (:func:`phasecat.pipelines.extract.frontend.select_bins`); where the
multiple-scattering correction applies they end where the single scattering of a window of bins falls
below MIN_SS_SNR times its total noise (:func:`phasecat.pipelines.extract.ms.fit.determined_bins`, the
very function the fit calls), and θ = atan(r/L) at the range's edges.  The predicted relative σ of p at
a bin is the window's noise over its single scattering.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .rawio import WHITE_LEVEL_14BIT

#: Samples of the G channel per pixel of an RGGB mosaic.
G_FRACTION = 0.5
#: The extraction's first multiple-scattering trace and its growth bound (schemas' ms_photons default).
EXTRACTION_MS_PHOTONS = 400_000
#: σt·L at or below which a medium counts as dilute: one capture is recommended.
DILUTE_TAU = 0.3
#: Gauss–Legendre points per bin for the annulus mean of E1.
_GL_POINTS = 4
#: Width of the angle bands of the reported per-band predictions, degrees.
BAND_DEG = 5.0


@dataclass(frozen=True)
class Design:
    """One candidate: depth (mm), dilution (× the medium's volume), captures of the bracket."""

    depth_mm: float
    dilution: float
    captures: int


@dataclass
class DesignPrediction:
    """What a design is predicted to measure.

    ``predicted_measured_deg`` is (θ_lo, θ_hi) of the measured range; ``reach_deg`` the widest angle
    at which the predicted relative σ of p is within the wanted accuracy (θ_hi without one);
    ``bands`` per band of BAND_DEG: its centre, E1 and E_ms (annulus means, per unit beam power and
    mm²) and the relative σ at the bin nearest the centre; ``limit`` what ends the range (``"screen"``,
    ``"multiple_scattering"`` or ``"noise"``); ``exposures`` one capture's bracket (relative times).
    """

    design: Design
    predicted_measured_deg: tuple[float, float]
    reach_deg: float
    tau: float
    ms_correction: bool
    limit: str
    theta_deg: np.ndarray = field(repr=False)
    sigma_rel: np.ndarray = field(repr=False)
    bands: list[dict[str, float]] = field(default_factory=list, repr=False)
    reaches_wanted: bool = False
    exposures: tuple[float, ...] = (1.0,)

    def to_dict(self) -> dict[str, Any]:
        d = self.design
        return {
            "depth_mm": d.depth_mm, "dilution": d.dilution, "captures": d.captures,
            "predicted_measured_deg": [round(v, 2) for v in self.predicted_measured_deg],
            "reach_deg": round(self.reach_deg, 2), "sigma_t_l": round(self.tau, 4),
            "ms_correction": self.ms_correction, "limit": self.limit, "reaches_wanted": self.reaches_wanted,
            "exposures": list(self.exposures),
            "bands": self.bands,
        }


@dataclass
class MeasurementPlan:
    """Every design's prediction, the recommended one (None when nothing reaches the wanted angle at
    the wanted accuracy) and a one-paragraph advice."""

    designs: list[DesignPrediction]
    recommended: DesignPrediction | None
    advice: str
    theta_wanted_deg: float | None
    accuracy_wanted: float

    def to_dict(self) -> dict[str, Any]:
        rec = self.recommended.to_dict() if self.recommended is not None else None
        if rec is not None:
            rec.pop("bands")
        return {
            "recommended": rec, "designs": [p.to_dict() for p in self.designs], "advice": self.advice,
            "theta_wanted_deg": self.theta_wanted_deg, "accuracy_wanted": self.accuracy_wanted,
        }


@dataclass(frozen=True)
class _Rig:
    screen_radius_mm: float
    pixel_pitch_mm: float
    beam_radius_mm: float
    e_per_dn: float
    read_noise_dn: float
    full_scale_dn: float
    exposures: tuple[float, ...]
    photons: int
    seed: int

    @property
    def bin_mm(self) -> float:
        """The front end's automatic bin width."""
        return max(2.0 * self.pixel_pitch_mm, self.screen_radius_mm / 300.0)

    @property
    def edges(self) -> np.ndarray:
        nb = int(math.ceil(self.screen_radius_mm / self.bin_mm - 1e-9))
        return np.arange(nb + 1, dtype=np.float64) * self.bin_mm


@dataclass
class _Screen:
    """One medium at one depth on the rig's bins: E1, E_ms and its extraction-count Monte Carlo σ."""

    depth_mm: float
    sigma_t: float
    sigma_s: float
    e1: np.ndarray
    e_ms: np.ndarray
    ms_se_per_sqrt_photon: np.ndarray
    e_ref: float
    paths_per_photon: float


def _positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return v


def _positive_list(name: str, values: Sequence[float]) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if not out:
        raise ValueError(f"{name} is empty")
    for v in out:
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must hold positive numbers, got {v!r}")
    return out


def _annulus_mean(fn: Any, edges: np.ndarray) -> np.ndarray:
    """Area mean of fn(r) over each annulus (Gauss–Legendre in r, weight r)."""
    x, w = np.polynomial.legendre.leggauss(_GL_POINTS)
    a, b = edges[:-1, None], edges[1:, None]
    r = 0.5 * (a + b) + 0.5 * (b - a) * x[None, :]
    vals = np.asarray(fn(r.ravel()), float).reshape(r.shape)
    return np.sum(vals * r * w[None, :], axis=1) / np.sum(r * w[None, :], axis=1)


def _screen(model: Any, *, depth_mm: float, sigma_t: float, sigma_s: float, rig: _Rig) -> _Screen:
    """E1 and E_ms of one medium per bin of the rig, per unit beam power."""
    from . import forward
    from .photon import Beam, Medium, SlabScene, simulate
    from .photon.tally import smooth_radial

    edges = rig.edges

    def e1_of(r: np.ndarray) -> np.ndarray:
        return np.asarray(forward.single_scattering_irradiance(
            r, phase=model, depth_mm=depth_mm, sigma_t=sigma_t, sigma_s=sigma_s,
            beam_radius_mm=rig.beam_radius_mm), float)

    e1 = _annulus_mean(e1_of, edges)
    beam = Beam("tophat", rig.beam_radius_mm) if rig.beam_radius_mm > 0 else Beam("pencil", 0.0)
    # tallied half as far again on the same bins: the running mean is one-sided in the last bins
    nb = edges.size - 1
    scene = SlabScene(depth_mm=depth_mm, media=(Medium("G", sigma_t, sigma_s, model),), beam=beam,
                      r_max_mm=float(edges[1] * (nb + nb // 2)), bins=nb + nb // 2)
    out = simulate(scene, photons=rig.photons, seed=rig.seed, engine="mc")
    ch = out.channels[0]
    e_ms, e_ms_se = (v[:nb] for v in smooth_radial(ch.radial[2], ch.radial_stderr[2]))
    area = math.pi * (edges[1:] ** 2 - edges[:-1] ** 2)
    r_ref = rig.beam_radius_mm + 3.0 * rig.pixel_pitch_mm
    e_ref = float(e1_of(np.array([r_ref]))[0]) + float(np.interp(r_ref, 0.5 * (edges[1:] + edges[:-1]), e_ms))
    return _Screen(
        depth_mm=depth_mm, sigma_t=sigma_t, sigma_s=sigma_s, e1=e1, e_ms=np.maximum(e_ms, 0.0),
        ms_se_per_sqrt_photon=np.asarray(e_ms_se, float) * math.sqrt(ch.photons), e_ref=e_ref,
        paths_per_photon=float(np.sum(ch.radial[2][:nb] * area)),
    )


def _data_noise(scr: _Screen, rig: _Rig, captures: int) -> tuple[np.ndarray, np.ndarray]:
    """(standard error of each bin's mean, whether the bin is saturated in every frame), per unit power."""
    edges = rig.edges
    e = scr.e1 + scr.e_ms
    gain = 0.5 * rig.full_scale_dn / (scr.e_ref * max(rig.exposures))  # DN per (power/mm²)·s
    times = np.asarray(rig.exposures, float)
    signal = gain * np.maximum(e, 0.0)[:, None] * times[None, :]          # DN per frame, per bin
    used = signal < rig.full_scale_dn
    # the frames merged with weights t²/(σ_read² + x·t/gain), x the rate: var(x) = 1 / Σ_k t_k²/var_k(DN)
    var_frame = rig.read_noise_dn**2 + 1.0 / 12.0 + signal / rig.e_per_dn
    info = captures * np.sum(np.where(used, times[None, :] ** 2 / var_frame, 0.0), axis=1)
    with np.errstate(divide="ignore"):
        sample_sd = np.where(info > 0, 1.0 / (gain * np.sqrt(np.maximum(info, 1e-300))), np.inf)
    # inner edge of a bin: the brightest of its samples in the shortest frame
    inner = np.maximum(_annulus_edge(scr, edges), e)
    saturated = gain * inner * float(np.min(times)) >= rig.full_scale_dn
    count = G_FRACTION * math.pi * (edges[1:] ** 2 - edges[:-1] ** 2) / rig.pixel_pitch_mm**2
    return sample_sd / np.sqrt(np.maximum(count, 1.0)), saturated


def _annulus_edge(scr: _Screen, edges: np.ndarray) -> np.ndarray:
    """E at each bin's inner edge, from the neighbouring bin means (a bin is brightest there)."""
    e = scr.e1 + scr.e_ms
    prev = np.concatenate(([e[0]], e[:-1]))
    return np.sqrt(np.maximum(e, 0.0) * np.maximum(prev, 0.0))


def _ms_applied(scr: _Screen, se: np.ndarray, y: np.ndarray) -> bool:
    """The extraction's automatic decision: correct unless the expected E_ms/E1 is far below the noise."""
    from phasecat.schemas import ChannelCoefficients

    from .extract.ms.decision import expected_ms_fraction

    coef = ChannelCoefficients(sigma_t=scr.sigma_t, sigma_s=scr.sigma_s)
    frac = expected_ms_fraction(coef, scr.depth_mm, None)
    rel = float(np.median(se / np.maximum(np.abs(y), 1e-300)))
    rel_angle = rel / math.sqrt(max(y.size / 50.0, 1.0))
    return not frac < 0.3 * rel_angle


def _extraction_ms_se(scr: _Screen, se: np.ndarray, k: slice) -> np.ndarray:
    """Monte Carlo σ of E_ms at the photon count the extraction's fit ends with: the smaller of the
    count whose noise is MS_NOISE_RATIO of the data's and the one giving TARGET_PATHS paths, at least
    the requested count and at most MAX_PHOTON_GROWTH times it; smoothed like the fit's model."""
    from .extract.ms.fit import MAX_PHOTON_GROWTH, MS_NOISE_RATIO, TARGET_PATHS

    per = scr.ms_se_per_sqrt_photon[k]
    need = per / np.maximum(MS_NOISE_RATIO * se, 1e-300)
    n_noise = float(np.median(need**2)) if need.size else 0.0
    n_paths = TARGET_PATHS / max(scr.paths_per_photon, 1e-12)
    n = min(max(min(n_noise, n_paths), EXTRACTION_MS_PHOTONS), MAX_PHOTON_GROWTH * EXTRACTION_MS_PHOTONS)
    return per / math.sqrt(max(n, 1.0))


def _window_sigma(r: np.ndarray, e1: np.ndarray, var_stat: np.ndarray, m: np.ndarray, *,
                  model_rel: float, window_rel: float = 0.08) -> np.ndarray:
    """Relative noise of each bin's window (the determined-bins rule's window): √Σvar + rel·ΣM over ΣE1."""
    out = np.empty(r.size)
    for i in range(r.size):
        w = np.abs(r - r[i]) <= window_rel * r[i] + 1e-9
        s1 = float(np.sum(e1[w]))
        noise = math.sqrt(float(np.sum(var_stat[w]))) + model_rel * float(np.sum(m[w]))
        out[i] = noise / s1 if s1 > 0 else math.inf
    return out


def _predict(scr: _Screen, rig: _Rig, design: Design, accuracy: float | None,
             theta_wanted: float | None) -> DesignPrediction:
    """The measured range and σ(θ) of one design, by the extraction's rules; the reach is the range's end,
    or with an ``accuracy`` the edge of the last bin before the first whose σ/p exceeds it."""
    from types import SimpleNamespace

    from .extract.frontend import MIN_BIN_COUNT
    from .extract.ms.fit import MS_MODEL_REL, determined_bins
    from .extract.ms.linearise import Model

    edges, L = rig.edges, scr.depth_mm
    lo_e, hi_e = edges[:-1], edges[1:]
    se, saturated = _data_noise(scr, rig, design.captures)
    sat = np.nonzero(saturated)[0]
    r_core = max(rig.beam_radius_mm + 3.0 * rig.pixel_pitch_mm, 2.0 * rig.bin_mm,
                 float(hi_e[sat[-1]]) if sat.size else 0.0)
    count = G_FRACTION * math.pi * (hi_e**2 - lo_e**2) / rig.pixel_pitch_mm**2
    idx = np.nonzero((lo_e >= r_core - 1e-9) & (count >= MIN_BIN_COUNT) & np.isfinite(se))[0]
    if idx.size < 2:
        raise ValueError(f"screen_radius_mm = {rig.screen_radius_mm!r} leaves fewer than two usable bins")
    k = slice(int(idx[0]), int(idx[-1]) + 1)
    r = (2.0 / 3.0) * (hi_e[k] ** 3 - lo_e[k] ** 3) / (hi_e[k] ** 2 - lo_e[k] ** 2)
    e1, e_ms, se_k = scr.e1[k], scr.e_ms[k], se[k]
    y = e1 + e_ms
    applied = _ms_applied(scr, se_k, y)
    if applied:
        ms_se = _extraction_ms_se(scr, se_k, k)
        sel = SimpleNamespace(r=r, se=se_k, y=y)
        model = Model(M=e_ms, M_se=ms_se, J=np.zeros((r.size, 1)), ess=float("nan"))
        n_keep = determined_bins(sel, e1[:, None], np.ones(1), model)
        sig = _window_sigma(r, e1, se_k**2 + ms_se**2, e_ms, model_rel=MS_MODEL_REL)
    else:
        n_keep, ms_se = r.size, np.zeros_like(e_ms)
        sig = _window_sigma(r, y, se_k**2, ms_se, model_rel=0.0)
    th_lo = math.degrees(math.atan2(float(lo_e[k][0]), L))
    th_hi = math.degrees(math.atan2(float(hi_e[k][n_keep - 1]), L))
    theta = np.degrees(np.arctan2(r, L))
    reach = th_hi
    if accuracy is not None:
        bad = np.nonzero(sig[:n_keep] > accuracy)[0]
        if bad.size:
            reach = th_lo if bad[0] == 0 else math.degrees(math.atan2(float(hi_e[k][bad[0] - 1]), L))
    if n_keep == r.size:
        limit = "screen"
    else:
        j = n_keep
        limit = "multiple_scattering" if MS_MODEL_REL * e_ms[j] + ms_se[j] > se_k[j] else "noise"
    pred = DesignPrediction(
        design=design, predicted_measured_deg=(th_lo, th_hi), reach_deg=reach, tau=scr.sigma_t * L,
        ms_correction=applied, limit=limit, theta_deg=theta, sigma_rel=sig,
        bands=_bands(theta, e1, e_ms, sig), exposures=rig.exposures,
    )
    pred.reaches_wanted = theta_wanted is None or reach >= theta_wanted - 1e-9
    return pred


def _bands(theta: np.ndarray, e1: np.ndarray, e_ms: np.ndarray, sig: np.ndarray) -> list[dict[str, float]]:
    """Per band of BAND_DEG: the bin nearest its centre."""
    out = []
    for c in np.arange(BAND_DEG / 2, 90.0, BAND_DEG):
        if c < theta[0] - BAND_DEG / 2 or c > theta[-1] + BAND_DEG / 2:
            continue
        i = int(np.argmin(np.abs(theta - c)))
        out.append({"theta_deg": float(c), "e1": float(e1[i]), "e_ms": float(e_ms[i]),
                    "ss_fraction": float(e1[i] / (e1[i] + e_ms[i])), "sigma_rel": float(sig[i])})
    return out


def _auto_bracket(scr: _Screen, rig: _Rig) -> tuple[float, ...]:
    """Exposures (relative to the longest) stepping down by 8× until the shortest records the halo
    at the spot's edge below full scale."""
    r_edge = rig.beam_radius_mm + rig.pixel_pitch_mm
    i = min(int(r_edge / rig.bin_mm), scr.e1.size - 1)
    ratio = (scr.e1[i] + scr.e_ms[i]) / scr.e_ref  # the halo there relative to the reference (half scale)
    times = [1.0]
    while 0.5 * ratio * times[-1] >= 1.0 and len(times) < 6:
        times.append(times[-1] / 8.0)
    return tuple(times)


def _advice(best: DesignPrediction, rec: DesignPrediction | None, theta_wanted: float | None, accuracy: float,
            rig: _Rig) -> str:
    if rec is not None:
        d = rec.design
        lo, hi = rec.predicted_measured_deg
        text = (f"L = {d.depth_mm:g} mm, dilution {d.dilution:g}×, {d.captures} capture"
                f"{'s' if d.captures > 1 else ''}: measured {lo:.1f}°–{hi:.1f}°")
        if rec.tau <= DILUTE_TAU:
            text += f" (dilute, σt·L = {rec.tau:.3g}: one capture suffices)"
        return text
    d = best.design
    edge = math.degrees(math.atan2(rig.screen_radius_mm, d.depth_mm))
    want = f"{theta_wanted:g}°" if theta_wanted is not None else "the wanted angle"
    text = (f"no design reaches {want} at σ/p ≤ {accuracy:g}; the widest is L = {d.depth_mm:g} mm, dilution "
            f"{d.dilution:g}×, {d.captures} capture(s), to {best.reach_deg:.1f}°")
    if best.limit == "screen" or (theta_wanted is not None and theta_wanted > edge):
        r_need = d.depth_mm * math.tan(math.radians(min(theta_wanted or edge, 85.0)))
        text += f"; its screen ends at {edge:.1f}°: a screen of radius ≥ {r_need:.0f} mm or a shorter path"
    elif best.limit == "multiple_scattering":
        text += "; multiple scattering drowns the signal there: a shorter path or more dilution"
    else:
        text += "; the data noise ends it: more captures, a shorter path or more dilution"
    return text


def plan_measurement(
    *,
    sigma_t: float,
    sigma_s: float,
    phase: Any,
    depth_mm: float,
    screen_radius_mm: float,
    pixel_pitch_mm: float,
    beam_radius_mm: float = 0.5,
    e_per_dn: float = 3.0,
    read_noise_dn: float = 2.0,
    white_level: int = WHITE_LEVEL_14BIT,
    black_level: float = 512,
    exposures: Sequence[float] | None = None,
    dilutions: Sequence[float] = (1, 2, 4),
    depths: Sequence[float] | None = None,
    captures: Sequence[int] = (1, 2, 4, 8),
    theta_wanted_deg: float | None = None,
    accuracy_wanted: float | None = None,
    photons: int = 400_000,
    seed: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> MeasurementPlan:
    """Predict the measured range of every design and recommend one.

    Parameters
    ----------
    sigma_t, sigma_s : float
        The undiluted medium's coefficients, mm⁻¹ (a dilution d divides both by d).
    phase : str or PhaseModel
        Its phase function (a spec such as ``"hg:0.9"`` or a model).
    depth_mm : float
        The rig's liquid depth, mm (the candidates' depths default to it alone).
    screen_radius_mm, pixel_pitch_mm, beam_radius_mm : float
        The screen radius the extraction may use, the pixel size on the screen and the beam's disc, mm.
    e_per_dn, read_noise_dn, white_level, black_level
        The sensor (the synthesiser's defaults).
    exposures : sequence of float, optional
        One capture's bracket, times relative to the longest; None: an automatic bracket (steps of 8×
        down to where the halo at the spot's edge stays below full scale).
    dilutions, depths, captures : sequences
        The candidates (each combination is a design).
    theta_wanted_deg : float, optional
        The angle the measured range must reach, degrees (None: the widest possible).
    accuracy_wanted : float, optional
        The largest relative σ of p acceptable up to that angle (default 1/MIN_SS_SNR, the
        extraction's own rule).
    photons, seed : int
        Photons per traced medium for E_ms, and its seed.
    progress : callable, optional
        Called with (media predicted, media in all) as each (depth, dilution) is done.

    Returns
    -------
    MeasurementPlan
        The designs sorted by depth, dilution and captures; the recommended one reaches the wanted
        angle at the wanted accuracy with the fewest captures (then the longest path, then the least
        dilution); without a wanted angle, the widest reach with the fewest captures.

    Raises
    ------
    ValueError
        For a value out of range, naming it.
    """
    from .extract.ms.fit import MIN_SS_SNR
    from .phase import coerce_phase

    st, ss = _positive("sigma_t", sigma_t), float(sigma_s)
    if not (math.isfinite(ss) and 0 < ss <= st):
        raise ValueError(f"sigma_s must be in (0, sigma_t], got {sigma_s!r}")
    model = coerce_phase(phase)
    L0 = _positive("depth_mm", depth_mm)
    full_scale = float(white_level) - float(black_level)
    if not full_scale > 0:
        raise ValueError(f"white_level must exceed black_level, got {white_level!r}")
    if not (math.isfinite(float(beam_radius_mm)) and beam_radius_mm >= 0):
        raise ValueError(f"beam_radius_mm must be ≥ 0, got {beam_radius_mm!r}")
    if not (math.isfinite(float(read_noise_dn)) and read_noise_dn >= 0):
        raise ValueError(f"read_noise_dn must be ≥ 0, got {read_noise_dn!r}")
    caps = sorted({int(c) for c in captures})
    if not caps or caps[0] < 1:
        raise ValueError(f"captures must hold whole numbers ≥ 1, got {list(captures)!r}")
    accuracy = 1.0 / MIN_SS_SNR if accuracy_wanted is None else _positive("accuracy_wanted", accuracy_wanted)
    if theta_wanted_deg is not None and not (0 < float(theta_wanted_deg) < 90):
        raise ValueError(f"theta_wanted_deg must be in (0, 90), got {theta_wanted_deg!r}")
    base = _Rig(
        screen_radius_mm=_positive("screen_radius_mm", screen_radius_mm),
        pixel_pitch_mm=_positive("pixel_pitch_mm", pixel_pitch_mm), beam_radius_mm=float(beam_radius_mm),
        e_per_dn=_positive("e_per_dn", e_per_dn), read_noise_dn=float(read_noise_dn), full_scale_dn=full_scale,
        exposures=(1.0,) if exposures is None else _positive_list("exposures", exposures),
        photons=int(_positive("photons", photons)), seed=int(seed),
    )
    if base.screen_radius_mm < 10 * base.bin_mm:
        raise ValueError(f"screen_radius_mm = {screen_radius_mm!r} is under 10 radial bins of {base.bin_mm:g} mm")
    preds: list[DesignPrediction] = []
    all_depths = sorted(_positive_list("depths", depths if depths is not None else (L0,)), reverse=True)
    all_dilutions = sorted(_positive_list("dilutions", dilutions))
    total = len(all_depths) * len(all_dilutions)
    for L in all_depths:
        for d in all_dilutions:
            if progress is not None:
                progress(len(preds) // len(caps), total)
            scr = _screen(model, depth_mm=L, sigma_t=st / d, sigma_s=ss / d, rig=base)
            rig = base if exposures is not None else _replace_exposures(base, _auto_bracket(scr, base))
            for n in caps:
                preds.append(_predict(scr, rig, Design(float(L), float(d), n),
                                      None if accuracy_wanted is None else accuracy, theta_wanted_deg))
    if progress is not None:
        progress(total, total)
    rec = _recommend(preds, theta_wanted_deg)
    best = max(preds, key=lambda p: (p.reach_deg, -p.design.captures))
    return MeasurementPlan(designs=preds, recommended=rec, advice=_advice(best, rec, theta_wanted_deg, accuracy, base),
                           theta_wanted_deg=theta_wanted_deg, accuracy_wanted=accuracy)


def _replace_exposures(rig: _Rig, times: tuple[float, ...]) -> _Rig:
    from dataclasses import replace

    return replace(rig, exposures=times)


def _recommend(preds: list[DesignPrediction], theta_wanted: float | None) -> DesignPrediction | None:
    """Fewest captures among the designs that reach the wanted angle (then the longest path, the rig as
    built, then the least dilution);
    without one, the widest reach (within 1°) with the fewest captures.  A dilute design needs one."""
    if theta_wanted is not None:
        ok = [p for p in preds if p.reaches_wanted]
        if not ok:
            return None
        return min(ok, key=lambda p: (p.design.captures, -p.design.depth_mm, p.design.dilution))
    widest = max(p.reach_deg for p in preds)
    near = [p for p in preds if p.reach_deg >= widest - 1.0]
    return min(near, key=lambda p: (p.design.captures, -p.design.depth_mm, p.design.dilution))


def plot_plan(plan: MeasurementPlan, path: str) -> None:
    """Predicted relative σ of p against θ per design (one capture count each: the fewest), the wanted
    accuracy and angle marked, written as a PNG to ``path``."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.4, 4.8), layout="constrained")
    ax = fig.add_subplot()
    fewest = min(p.design.captures for p in plan.designs)
    for p in plan.designs:
        d = p.design
        if d.captures != fewest and (plan.recommended is None or p is not plan.recommended):
            continue
        lo, hi = p.predicted_measured_deg
        inside = (p.theta_deg >= lo - 1e-9) & (p.theta_deg <= hi + 1e-9)
        style = "-" if p is plan.recommended else "--"
        ax.plot(p.theta_deg[inside], p.sigma_rel[inside], style, lw=2.2 if p is plan.recommended else 1.2,
                label=f"L {d.depth_mm:g} mm, ×{d.dilution:g}, {d.captures} capt.: {lo:.0f}°–{hi:.0f}°")
    ax.axhline(plan.accuracy_wanted, color="k", lw=0.8, ls=":", label=f"σ/p = {plan.accuracy_wanted:.2g}")
    if plan.theta_wanted_deg is not None:
        ax.axvline(plan.theta_wanted_deg, color="k", lw=0.8, ls="-.", label=f"θ wanted {plan.theta_wanted_deg:g}°")
    ax.set_yscale("log")
    ax.set_xlabel("θ (degrees)")
    ax.set_ylabel("predicted σ/p over the rule's window")
    ax.set_title("Predicted precision per design (solid: recommended)")
    ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.savefig(path, format="png", dpi=110)
