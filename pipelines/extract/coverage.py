"""Coverage and normalisation: fit HG / two-lobe HG to the measured range, fill the rest, ∫p dω = 1.

Normalisation needs the whole sphere, the screen sees only [θmin, θmax]; the
unmeasured range (the forward peak under the direct beam, the large angles
beyond the screen, the whole back hemisphere) is filled by the model that fits
the measured samples best (by AIC), and the `measured` mask says which values
are data.  The spread between the two models' fills is the model part of the
scale uncertainty.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from phasecat.schemas.phase import PhaseFit

#: Relative 1σ claimed at least for the mass filled in from a model (even when it meets the data).
FILL_FLOOR = 0.03


def hg_pdf(theta: np.ndarray, g: float | np.ndarray) -> np.ndarray:
    """Henyey–Greenstein p(θ), sr⁻¹, ∫p dω = 1."""
    mu = np.cos(theta)
    return (1.0 - g * g) / (4.0 * math.pi * np.power(1.0 + g * g - 2.0 * g * mu, 1.5))


def two_hg_pdf(theta: np.ndarray, w: float, g1: float, g2: float) -> np.ndarray:
    return w * hg_pdf(theta, g1) + (1.0 - w) * hg_pdf(theta, g2)


def sphere_integral(theta: np.ndarray, values: np.ndarray) -> float:
    """∫p dω with the trapezoid rule in μ = cosθ (the schema's own rule)."""
    mu = np.cos(theta)
    return float(2.0 * math.pi * np.sum(0.5 * (values[1:] + values[:-1]) * (mu[:-1] - mu[1:])))


def sphere_weights(theta: np.ndarray) -> np.ndarray:
    """w with ∫p dω = w @ p for the trapezoid rule in μ."""
    mu = np.cos(theta)
    d = mu[:-1] - mu[1:]
    w = np.zeros_like(theta)
    w[:-1] += 0.5 * d
    w[1:] += 0.5 * d
    return 2.0 * math.pi * w


def mean_cosine(theta: np.ndarray, values: np.ndarray) -> float:
    return sphere_integral(theta, values * np.cos(theta)) / sphere_integral(theta, values)


def output_grid(n: int, theta_c: float = 0.02) -> np.ndarray:
    """n angles on [0, π], refined near the forward peak: θ = θc (e^{s u} − 1), u ∈ [0, 1]."""
    s = math.log(math.pi / theta_c + 1.0)
    u = np.linspace(0.0, 1.0, n)
    t = theta_c * np.expm1(s * u)
    t[0], t[-1] = 0.0, math.pi
    return t


@dataclass
class ModelFit:
    model: str
    params: dict[str, float]
    scale: float
    chi2: float
    n: int
    aic: float
    residual_rms_log: float
    theta_range: tuple[float, float]

    def pdf(self, theta: np.ndarray) -> np.ndarray:
        if self.model == "hg":
            return self.scale * hg_pdf(theta, self.params["g"])
        return self.scale * two_hg_pdf(theta, self.params["weight"], self.params["g1"], self.params["g2"])

    def to_schema(self) -> PhaseFit:
        return PhaseFit(
            model=self.model,
            params=dict(self.params),
            theta_range=self.theta_range,
            residual_rms_log=float(self.residual_rms_log),
            n_points=self.n,
        )


@dataclass
class _Res:
    x: np.ndarray
    cost: float


def _fit(
    theta: np.ndarray, y: np.ndarray, rel: np.ndarray, model: str, g_start: float | None = None
) -> ModelFit | None:
    """Least squares of ln(scale × model) to ln y, residuals in units of the relative error ``rel``."""
    pos = (y > 0) & np.isfinite(rel)
    if pos.sum() < 4:
        return None
    th, ly, wr = theta[pos], np.log(y[pos]), 1.0 / rel[pos]

    def shape(q: np.ndarray) -> np.ndarray:
        if model == "hg":
            return hg_pdf(th, q[0])
        return two_hg_pdf(th, q[0], q[1], q[2])

    def log_scale(ls: np.ndarray) -> float:
        return float(np.sum(wr**2 * (ly - ls)) / np.sum(wr**2))

    def resid(q: np.ndarray) -> np.ndarray:
        ls = np.log(np.maximum(shape(q), 1e-300))
        return (ls + log_scale(ls) - ly) * wr

    if model == "hg":
        # one parameter: a bounded scalar search in atanh(g) is faster and as good as least squares
        from scipy.optimize import minimize_scalar

        res1 = minimize_scalar(
            lambda u: float(np.sum(resid(np.array([math.tanh(u)])) ** 2)),
            bounds=(math.atanh(-0.95), math.atanh(0.9995)), method="bounded", options={"xatol": 1e-5},
        )
        g_hg = math.tanh(float(res1.x))
        starts = [np.array([g_hg])]
        lb, ub = [-0.95], [0.9995]
    else:
        # a backward second lobe stays modest: the back hemisphere is never measured
        g0 = float(np.clip(g_start if g_start is not None else 0.9, 0.0, 0.99))
        starts = [np.array(s) for s in ((0.7, min(0.99, g0 + 0.5 * (1 - g0)), max(0.0, 2 * g0 - 1)), (0.9, g0, -0.2))]
        lb, ub = [0.0, 0.0, -0.5], [1.0, 0.9995, 0.9995]
    best: Any = None
    if model != "hg":
        # optimise from the better of the starts only (fits run several times per channel)
        starts = [min(starts, key=lambda q: float(np.sum(resid(q) ** 2)))]
    for q0 in starts:
        if model == "hg":
            # polish nothing: report the scalar optimum through the common path below
            best = _Res(q0, 0.5 * float(np.sum(resid(q0) ** 2)))
            break
        try:
            res = least_squares(resid, q0, bounds=(lb, ub), method="trf", x_scale="jac", max_nfev=100)
        except (ValueError, FloatingPointError):
            continue
        if np.isfinite(res.cost) and (best is None or res.cost < best.cost):
            best = res
    if best is None:
        return None
    q = best.x
    ls = np.log(np.maximum(shape(q), 1e-300))
    a = math.exp(log_scale(ls))
    chi2 = float(2.0 * best.cost)
    k = 2 if model == "hg" else 4
    rms = float(np.sqrt(np.mean((ls + math.log(a) - ly) ** 2)))
    params = {"g": float(q[0])} if model == "hg" else {"weight": float(q[0]), "g1": float(q[1]), "g2": float(q[2])}
    return ModelFit(
        model=model,
        params=params,
        scale=a,
        chi2=chi2,
        n=int(th.size),
        aic=chi2 + 2 * k,
        residual_rms_log=rms,
        theta_range=(float(th[0]), float(th[-1])),
    )


def fit_models(theta: np.ndarray, y: np.ndarray, sigma: np.ndarray) -> list[ModelFit]:
    """HG and two-lobe HG fits (scaled, in log space) to the measured samples, best (lowest AIC) first."""
    y = np.asarray(y, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.asarray(sigma, float) / np.abs(y)
    rel = np.sqrt(np.nan_to_num(rel, nan=np.inf, posinf=np.inf) ** 2 + 0.02**2)  # 2 % model floor
    hg = _fit(theta, y, rel, "hg")
    two = _fit(theta, y, rel, "2hg", g_start=hg.params["g"] if hg else None)
    fits = [f for f in (hg, two) if f is not None]
    fits.sort(key=lambda f: f.aic)
    return fits


#: χ² above its minimum (in units of the reduced χ², at least 1) within which an HG asymmetry is still
#: consistent with the measured samples: ≈ 2σ for one parameter.
PROFILE_DELTA_CHI2 = 4.0
#: Asymmetries scanned for the profile of the HG fit (a grid uniform in atanh g, dense near ±1).
_PROFILE_G = np.tanh(np.linspace(math.atanh(-0.95), math.atanh(0.9995), 97))


def hg_profile(theta: np.ndarray, y: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The HG asymmetries consistent with the measured samples, and the scale of each.

    The measured cone alone may not fix g: the tail of a strongly forward HG has the same shape for
    every g near 1 (p ∝ (1 − g²) θ⁻³), and a weakly forward or backward medium shows only a gently
    varying part of its curve.  The fill of the unmeasured range, and with it the normalisation,
    then rests on a g the data do not decide.  Returns (g values, scales) of every g on a grid whose
    χ² (scale fitted in closed form, the 2 % model floor of :func:`fit_models`) lies within
    :data:`PROFILE_DELTA_CHI2` × max(1, χ²_min / dof) of the best.
    """
    y = np.asarray(y, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.asarray(sigma, float) / np.abs(y)
    rel = np.sqrt(np.nan_to_num(rel, nan=np.inf, posinf=np.inf) ** 2 + 0.02**2)
    pos = (y > 0) & np.isfinite(rel)
    if pos.sum() < 4:
        return np.zeros(0), np.zeros(0)
    th, ly, w2 = theta[pos], np.log(y[pos]), 1.0 / rel[pos] ** 2
    ls = np.log(np.maximum(hg_pdf(th[None, :], _PROFILE_G[:, None]), 1e-300))
    a = np.sum(w2 * (ly - ls), axis=1) / np.sum(w2)
    chi2 = np.sum(w2 * (ls + a[:, None] - ly) ** 2, axis=1)
    dof = max(int(pos.sum()) - 2, 1)
    best = float(np.min(chi2))
    ok = chi2 <= best + PROFILE_DELTA_CHI2 * max(1.0, best / dof)
    return _PROFILE_G[ok], np.exp(a[ok])


@dataclass
class Filled:
    values: np.ndarray  # unnormalised: data inside the measured range, model outside
    measured: np.ndarray
    fit: ModelFit | None
    fits: list[ModelFit]
    norm: float  # ∫ values dω
    norm_model_std: float  # model spread of the normalisation integral
    unmeasured: float  # ∫ over the unmeasured range
    alternative: np.ndarray  # the runner-up fill, for the per-sample extrapolation spread
    g_range: tuple[float, float] | None = None  # HG asymmetries consistent with the data (profile)
    fill_range: tuple[np.ndarray, np.ndarray] | None = None  # lowest / highest consistent fill (unnormalised)


#: Decay length (in t = ln(θ + θc)) over which the fill's slope correction fades out beyond a boundary.
JOIN_DECAY_T = 0.2
#: Largest slope correction d ln(data/model)/dt taken over: its bump beyond the boundary peaks at
#: slope × decay / e, so at most ≈ 11 % (a noisy end of the data must not bend the fill by decades).
JOIN_MAX_SLOPE = 1.5
#: θc of the join variable t, rad (as the estimator's smoothness variable).
JOIN_THETA_C = 0.02


def edge_distance(theta: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """Each angle's distance from the nearest end of the measured range in the join variable t = ln(θ + θc),
    over :data:`JOIN_DECAY_T` (0 inside the range): how far a fill sample is from the data it continues."""
    idx = np.flatnonzero(measured)
    t = np.log(theta + JOIN_THETA_C)
    dist = np.where(theta < theta[idx[0]], t[idx[0]] - t, np.where(theta > theta[idx[-1]], t - t[idx[-1]], 0.0))
    return np.maximum(dist, 0.0) / JOIN_DECAY_T


def _boundary_line(t: np.ndarray, lr: np.ndarray, near: np.ndarray, b: int) -> tuple[float, float] | None:
    """Value and slope at t_b of a straight line through ln(data/model) over the ``near`` samples."""
    good = near[np.isfinite(lr[near])]
    if good.size < 3:
        return None
    x = t[good] - t[b]
    y = lr[good]
    xm, ym = float(np.mean(x)), float(np.mean(y))
    sxx = float(np.sum((x - xm) ** 2))
    slope = float(np.sum((x - xm) * (y - ym)) / sxx) if sxx > 0 else 0.0
    return ym - slope * xm, slope


def _matched_fill(theta: np.ndarray, values: np.ndarray, m: np.ndarray, fit: ModelFit) -> tuple[np.ndarray, list[float]]:
    """The model outside the measured range, joined smoothly to the data on each side.

    In ln p the fill is ln model + d_far + (d_b − d_far)(1 + x)e^(−x) + d'_b·Δt·e^(−x), Δt = t − t_b,
    x = |Δt| / :data:`JOIN_DECAY_T`, t = ln(θ + θc): d_b and d'_b are the value at the boundary sample b
    and the slope of a straight line through ln(data/model) over the nearest measured samples, d_far the
    log-mean ratio over those samples (which sets the fill's mass far from the boundary).  So the curve has neither
    a step nor a kink where the data end.  Returns (filled values, |ln ratio| per side: the log-mean
    mismatch of model and data over the nearest samples, a measure of how well the model extrapolates).
    """
    model = np.clip(fit.pdf(theta), 1e-300, None)
    idx = np.nonzero(m)[0]
    out = np.where(m, values, model)
    t = np.log(theta + JOIN_THETA_C)
    with np.errstate(divide="ignore", invalid="ignore"):
        lr = np.where(values > 0, np.log(np.where(values > 0, values, 1.0) / model), np.nan)
    mism: list[float] = []
    positions = np.arange(theta.size)
    for side, near in (("fwd", idx[: max(4, idx.size // 20)]), ("tail", idx[-max(5, idx.size // 10):])):
        good = near[np.isfinite(lr[near])]
        ratio = float(np.exp(np.mean(lr[good]))) if good.size else 1.0
        mism.append(abs(math.log(float(np.clip(ratio, 0.1, 10.0)))))
        b = int(idx[0] if side == "fwd" else idx[-1])
        line = _boundary_line(t, lr, near, b)
        # the line's value at the boundary, not the boundary sample alone: as continuous as the data's
        # own trend there and steadier from one iteration to the next than a single noisy sample
        d_b, slope = line if line is not None else (math.log(ratio), 0.0)
        d_b = float(np.clip(d_b, -math.log(10.0), math.log(10.0)))
        slope = float(np.clip(slope, -JOIN_MAX_SLOPE, JOIN_MAX_SLOPE))
        zone = (positions < idx[0]) if side == "fwd" else (positions > idx[-1])
        # far from the boundary the model at the log-mean ratio of the nearest samples (the mass of the
        # fill); at the boundary the line's value and slope, blended with (1 + x)·e^(−x), whose slope
        # vanishes at x = 0, so value and slope both match there
        d_far = math.log(float(np.clip(ratio, 0.1, 10.0)))
        x = np.abs(t - t[b]) / JOIN_DECAY_T
        decay = np.exp(-x)
        corr = d_far + (d_b - d_far) * (1.0 + x) * decay + slope * (t - t[b]) * decay
        out = np.where(zone, model * np.exp(np.clip(corr, -30.0, 30.0)), out)
    return np.clip(out, 0.0, None), mism


def fill_and_normalise(
    theta: np.ndarray, values: np.ndarray, sigma: np.ndarray, measured: np.ndarray
) -> Filled:
    """Fill the unmeasured samples from the best fit; return the sphere integral and its model spread.

    Raises:
        ValueError: when fewer than 4 measured samples are positive (nothing to fit).
    """
    m = measured & np.isfinite(values)
    fits = fit_models(theta[m], values[m], sigma[m])
    if not fits:
        raise ValueError(
            f"only {int(np.sum(values[m] > 0))} positive measured samples: too few to fit the unmeasured range"
        )
    best = fits[0]
    # Akaike-weighted average of the fills: a continuous function of the data (a hard switch between
    # models would make iterations such as the multiple-scattering correction jump)
    aic = np.array([f.aic for f in fits])
    wts = np.exp(-0.5 * np.clip(aic - aic.min(), 0.0, 700.0))
    wts /= wts.sum()
    fills = [_matched_fill(theta, values, m, f) for f in fits]
    out = np.sum([w_ * f_[0] for w_, f_ in zip(wts, fills, strict=True)], axis=0)
    mism = [float(np.sum([w_ * f_[1][k] for w_, f_ in zip(wts, fills, strict=True)])) for k in range(2)]
    norm = sphere_integral(theta, out)
    idx = np.nonzero(m)[0]
    w = sphere_weights(theta)
    fwd = float(np.sum(w[: idx[0]] * out[: idx[0]]))
    tail = float(np.sum(w[idx[-1] + 1 :] * out[idx[-1] + 1 :]))
    unmeasured = fwd + tail
    # honest about the fill: a model that does not meet the data at a boundary extrapolates poorly
    side_std = math.hypot(fwd * max(FILL_FLOOR, mism[0]), tail * max(FILL_FLOOR, mism[1]))
    alt = out
    spread = 0.0
    for f_vals, _ in fills:
        d = abs(sphere_integral(theta, f_vals) - norm)
        if d >= spread:
            spread, alt = d, f_vals
    # the g the measured cone does not decide: every HG consistent with the data fills differently
    g_ok, scales = hg_profile(theta[m], values[m], sigma[m])
    g_range = None
    fill_range = None
    if g_ok.size:
        g_range = (float(g_ok.min()), float(g_ok.max()))
        prof_fills = []
        for g_, a_ in zip(g_ok, scales, strict=True):
            f_ = ModelFit("hg", {"g": float(g_)}, float(a_), 0.0, 0, 0.0, 0.0, (0.0, 0.0))
            prof_fills.append(_matched_fill(theta, values, m, f_)[0])
        norms = np.array([sphere_integral(theta, f_) for f_ in prof_fills])
        lo_i, hi_i = int(np.argmin(norms)), int(np.argmax(norms))
        fill_range = (prof_fills[lo_i], prof_fills[hi_i])
        # half the spread of the consistent normalisations (≈ 1σ of a 2σ interval), one-sided to the
        # far end: the best fill need not lie at the centre of the range
        prof_spread = 0.5 * max(abs(norms[hi_i] - norm), abs(norm - norms[lo_i]))
        if g_ok.max() >= _PROFILE_G[-1] or g_ok.min() <= _PROFILE_G[0]:
            # consistent up to the end of the scan: a peak inside the unmeasured cone (mass ∝ 1/(1 − g²))
            # that the data do not bound, so neither is the normalisation
            prof_spread = max(prof_spread, norm)
        if prof_spread > spread:
            spread = prof_spread
            alt = prof_fills[hi_i] if abs(norms[hi_i] - norm) >= abs(norm - norms[lo_i]) else prof_fills[lo_i]
    model_std = math.hypot(side_std, spread)
    return Filled(out, m, best, fits, norm, model_std, unmeasured, alt, g_range, fill_range)


def g_uncertainty(theta: np.ndarray, filled: Filled, cov: np.ndarray | None = None) -> float:
    """1σ of g = ∫ μ p dω: the spread over the fills consistent with the data (half the range of the
    g's of the profile's extreme fills and the runner-up model), and the statistical part from the
    raw-scale covariance ``cov`` of the measured samples (linearised)."""
    g0 = mean_cosine(theta, filled.values)
    cands = [filled.alternative] + (list(filled.fill_range) if filled.fill_range is not None else [])
    dev = max((abs(mean_cosine(theta, c) - g0) for c in cands if sphere_integral(theta, c) > 0), default=0.0)
    var_stat = 0.0
    if cov is not None:
        w = sphere_weights(theta) * filled.measured
        J = w * (np.cos(theta) - g0) / filled.norm
        var_stat = float(max(J @ cov @ J, 0.0))
    return float(math.hypot(0.5 * dev, math.sqrt(var_stat)))


def measured_share(theta: np.ndarray, values: np.ndarray, measured: np.ndarray) -> tuple[float, float]:
    """(∫ p dω, ∫ μ p dω) over the measured samples of a normalised table: the mass and the part of
    g that rest on data (trapezoid in μ, the cells between measured samples)."""
    mu = np.cos(theta)
    d = mu[:-1] - mu[1:]
    both = measured[:-1] & measured[1:]
    f = values * 1.0
    mass = float(2 * math.pi * np.sum((0.5 * (f[1:] + f[:-1]) * d)[both]))
    gm = float(2 * math.pi * np.sum((0.5 * (f[1:] * mu[1:] + f[:-1] * mu[:-1]) * d)[both]))
    return mass, gm
