"""Least-squares fits of HG and two-lobe HG to a tabulated phase function, in log space.

:func:`fit_hg`, :func:`fit_two_lobe_hg` and :func:`fit_best` (the lower BIC or AIC) return a
:class:`PhaseFit`: the normalised model, the fitted scale, the rms log residual and AIC/BIC.
Angles in radians, values in any scale (the scale is fitted).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from ._base import FloatArray, _angles_xy
from .models import HenyeyGreenstein, TwoLobeHG, _hg_pdf_xy

if TYPE_CHECKING:  # pragma: no cover
    from phasecat.schemas.phase import PhaseFit as PhaseFitRecord

#: Largest |g| accepted by the fits (the models accept anything with |g| < 1).
_FIT_G_MAX = 0.9999


@dataclass(frozen=True)
class PhaseFit:
    """A parametric model fitted to a table: ``model`` (normalised), its ``params`` (``scale`` is the
    fitted factor data/model), rms of the weighted log residual, points used, and AIC/BIC."""

    model: HenyeyGreenstein | TwoLobeHG
    params: dict[str, float]
    residual_rms_log: float
    n_points: int
    theta_range: tuple[float, float]
    aic: float
    bic: float

    @property
    def kind(self) -> str:
        return self.model.name

    def to_record(self) -> PhaseFitRecord:
        """As the catalogue's ``schemas.PhaseFit`` record."""
        from phasecat.schemas.phase import PhaseFit as Record

        return Record(
            model=self.model.name,
            params=dict(self.params),
            theta_range=self.theta_range,
            residual_rms_log=self.residual_rms_log,
            n_points=self.n_points,
        )


@dataclass(frozen=True)
class _FitData:
    theta: FloatArray
    logv: FloatArray
    w: FloatArray
    x: FloatArray
    y: FloatArray
    theta_range: tuple[float, float]
    chi2_weights: bool


def _fit_data(theta: ArrayLike, values: ArrayLike, theta_range: tuple[float, float] | None,
              weights: ArrayLike | None) -> _FitData:
    th = np.asarray(theta, dtype=np.float64).ravel()
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size != th.size:
        raise ValueError(f"values has {v.size} samples but theta has {th.size}")
    for nm, arr in (("theta", th), ("values", v)):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise ValueError(f"{nm}[{bad[0]}] = {arr[bad[0]]!r} is not finite")
    if weights is None:
        w = np.ones_like(th)
    else:
        w = np.asarray(weights, dtype=np.float64).ravel()
        if w.size != th.size:
            raise ValueError(f"weights has {w.size} samples but theta has {th.size}")
        bad = np.flatnonzero(~np.isfinite(w) | (w < 0))
        if bad.size:
            raise ValueError(f"weights[{bad[0]}] = {w[bad[0]]!r} must be finite and ≥ 0")
    if theta_range is None:
        lo, hi = 0.0, math.pi
    else:
        try:
            lo, hi = (float(theta_range[0]), float(theta_range[1]))
        except (TypeError, IndexError, ValueError):
            raise ValueError(f"theta_range = {theta_range!r} must be (lo, hi) in radians") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"theta_range = {theta_range!r} must be finite with lo < hi")
    sel = (th >= lo) & (th <= hi) & (v > 0) & (w > 0)
    if np.count_nonzero(sel) < 5:
        raise ValueError(
            f"only {np.count_nonzero(sel)} positive samples with weight > 0 in theta_range = ({lo!r}, {hi!r}); "
            "a fit needs at least 5"
        )
    x, y = _angles_xy(th[sel])
    return _FitData(th[sel], np.log(v[sel]), w[sel], x, y, (lo, hi), weights is not None)


def _profiled(d: _FitData, logm: FloatArray) -> tuple[float, float]:
    """Best log-scale for a model shape, and the weighted residual sum of squares."""
    r = d.logv - logm
    ls = float(np.sum(d.w * r) / np.sum(d.w))
    return ls, float(np.sum(d.w * (r - ls) ** 2))


def _criteria(d: _FitData, rss: float, k: int) -> tuple[float, float]:
    n = d.theta.size
    if d.chi2_weights:  # weights are 1/σ² of ln p: rss is χ²
        base = rss
    else:  # unknown σ, Gaussian in ln p
        base = n * math.log(max(rss / n, 1e-24))
    return base + 2.0 * k, base + k * math.log(n)


def _g_of(q: float) -> float:
    return _FIT_G_MAX * math.tanh(q)


def _q_of(g: float) -> float:
    return math.atanh(max(min(g / _FIT_G_MAX, 1 - 1e-12), -1 + 1e-12))


def _finish(d: _FitData, model: HenyeyGreenstein | TwoLobeHG, params: dict[str, float], k: int) -> PhaseFit:
    logm = np.log(model._pdf_xy(d.x, d.y) if isinstance(model, TwoLobeHG) else _hg_pdf_xy(model.g, d.x, d.y))
    ls, rss = _profiled(d, logm)
    params = {**params, "scale": math.exp(ls)}
    aic, bic = _criteria(d, rss, k)
    rms = math.sqrt(rss / float(np.sum(d.w)))
    return PhaseFit(model, params, rms, int(d.theta.size), d.theta_range, aic, bic)


def fit_hg(
    theta: ArrayLike,
    values: ArrayLike,
    *,
    theta_range: tuple[float, float] | None = None,
    weights: ArrayLike | None = None,
) -> PhaseFit:
    """Least-squares fit of c·HG(g) to ``values`` in log space over ``theta_range`` (radians).

    Minimises Σ w_i (ln v_i − ln c − ln HG(θ_i; g))² over g and the scale c (profiled out exactly),
    using samples with v > 0 inside the range.  ``weights`` (≥ 0) are typically 1/σ² of ln v, i.e.
    (v/σ_v)²; with them AIC/BIC use χ², without them the residual variance.
    """
    from scipy.optimize import least_squares

    d = _fit_data(theta, values, theta_range, weights)
    sw = np.sqrt(d.w)

    def resid(q: FloatArray) -> FloatArray:
        logm = np.log(_hg_pdf_xy(_g_of(float(q[0])), d.x, d.y))
        r = d.logv - logm
        ls = np.sum(d.w * r) / np.sum(d.w)
        return np.asarray(sw * (r - ls))

    grid = np.linspace(-0.99, 0.999, 61)
    costs = [float(np.sum(resid(np.array([_q_of(g)])) ** 2)) for g in grid]
    best = float(grid[int(np.argmin(costs))])
    sol = least_squares(resid, x0=[_q_of(best)], method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    g = _g_of(float(sol.x[0]))
    return _finish(d, HenyeyGreenstein(g), {"g": g}, k=2)


def fit_two_lobe_hg(
    theta: ArrayLike,
    values: ArrayLike,
    *,
    theta_range: tuple[float, float] | None = None,
    weights: ArrayLike | None = None,
) -> PhaseFit:
    """Least-squares fit of c·[w·HG(g1) + (1 − w)·HG(g2)] in log space (see :func:`fit_hg`).

    Multi-start (a coarse grid of (w, g1, g2) ranked by cost, the best few refined); the result is
    ordered so that g1 ≥ g2.
    """
    from scipy.optimize import least_squares

    d = _fit_data(theta, values, theta_range, weights)
    sw = np.sqrt(d.w)
    p1_cache: dict[float, FloatArray] = {}

    def lobe(g: float) -> FloatArray:
        if g not in p1_cache:
            p1_cache[g] = _hg_pdf_xy(g, d.x, d.y)
        return p1_cache[g]

    def resid_params(w: float, g1: float, g2: float, cached: bool = False) -> FloatArray:
        if cached:
            m = w * lobe(g1) + (1 - w) * lobe(g2)
        else:
            m = w * _hg_pdf_xy(g1, d.x, d.y) + (1 - w) * _hg_pdf_xy(g2, d.x, d.y)
        r = d.logv - np.log(np.maximum(m, 1e-300))
        ls = np.sum(d.w * r) / np.sum(d.w)
        return np.asarray(sw * (r - ls))

    def unpack(z: FloatArray) -> tuple[float, float, float]:
        w = 1.0 / (1.0 + math.exp(-float(np.clip(z[0], -40, 40))))
        return w, _g_of(float(z[1])), _g_of(float(z[2]))

    def resid(z: FloatArray) -> FloatArray:
        return resid_params(*unpack(z))

    starts = []
    for g1 in (0.3, 0.5, 0.7, 0.8, 0.9, 0.95, 0.98, 0.995):
        for g2 in (-0.7, -0.4, -0.1, 0.2, 0.5, 0.7, 0.85, 0.93):
            if g2 >= g1:
                continue
            for w in (0.1, 0.3, 0.6, 0.85, 0.97):
                starts.append((float(np.sum(resid_params(w, g1, g2, cached=True) ** 2)), w, g1, g2))
    starts.sort()
    best = None
    for _, w, g1, g2 in starts[:6]:
        z0 = np.array([math.log(w / (1 - w)), _q_of(g1), _q_of(g2)])
        sol = least_squares(resid, x0=z0, method="trf", xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=2000)
        if best is None or sol.cost < best.cost:
            best = sol
    assert best is not None
    w, g1, g2 = unpack(best.x)
    if g2 > g1:
        w, g1, g2 = 1.0 - w, g2, g1
    model = TwoLobeHG(w, g1, g2)
    return _finish(d, model, {"weight": w, "g1": g1, "g2": g2}, k=4)


def fit_best(
    theta: ArrayLike,
    values: ArrayLike,
    *,
    theta_range: tuple[float, float] | None = None,
    weights: ArrayLike | None = None,
    criterion: str = "bic",
) -> PhaseFit:
    """Fit HG and two-lobe HG and return the one with the lower ``criterion`` ('bic' or 'aic')."""
    if criterion not in ("bic", "aic"):
        raise ValueError(f"criterion = {criterion!r} must be 'bic' or 'aic'")
    one = fit_hg(theta, values, theta_range=theta_range, weights=weights)
    two = fit_two_lobe_hg(theta, values, theta_range=theta_range, weights=weights)
    return two if getattr(two, criterion) < getattr(one, criterion) else one
