"""One curve from several rigs' curves of one medium and channel: a joint fit with a scale per rig.

Each rig's table is normalised on the sphere with its own fill of the angles it did not measure, so two
correct rigs that measured different ranges disagree by a constant factor over the angles they share:
the factor is set by the mass their fills give the unmeasured angles.  Averaging their values per angle
and renormalising afterwards mixes those factors with the fills' shapes.  The combination here is a
least-squares fit instead:

    pₖ(θᵢ) ≈ aₖ · q(θᵢ)   for every angle θᵢ that rig k measured,

with q free at every angle of the **union** of the measured ranges and one free scale aₖ per rig (a
nuisance parameter), minimising

    χ² = Σₖ Σᵢ (pₖᵢ − aₖ qᵢ)² / σₖᵢ² + Σₖ (aₖ − 1)² / sₖ²,

σₖᵢ the shape part of the rig's σ and sₖ its level's relative σ (``level_rel_sigma``): the first sum
decides the shape and the ratios of the scales, the second the overall level, so the level of the
result is the rigs' own levels weighted by how well each knows it — never a fill's.  q is profiled out
(for given scales it is a weighted mean per angle) and the scales are fitted by Levenberg–Marquardt.
Then:

* outside the union, q is the fill of the rig(s) whose measured range reaches that end (divided by
  their scale), so it joins the measured part where it ends; fills of rigs that stop earlier never
  enter, and no fill ever outvotes a measurement;
* q is normalised to ∫q dω = 1 over the sphere; σ of the measured angles carries the uncertainty of
  that normalisation (the fill's σ summed over the fill's solid angle, fully correlated);
* σ of q is the fit's, (Σₖ aₖ²/σₖᵢ²)^(-1/2), multiplied by the Birge ratio √(χ²/dof) when it exceeds 1
  (the rigs scatter more than their σ allow).

A rig whose measured range shares fewer than :data:`MIN_OVERLAP` angles with the others keeps aₖ = 1
(its own normalisation: nothing else can set it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..schemas import Channel, PhaseFunctionTable, Provenance

#: Angles measured in all needed for a combination.
MIN_MEASURED = 5
#: Angles a rig must share with the others for its scale to be fitted.
MIN_OVERLAP = 5
#: The level of a table that states none (relative σ): weak, so the others' levels and the data decide.
UNKNOWN_LEVEL = 1.0
#: A shape σ is at least this fraction of the table's σ (the level part is taken out of it).
STAT_FLOOR = 0.05
#: The fill beyond the union may be scaled by at most this factor (either way) to reach ∫p dω = 1.
MAX_FILL_SCALE = 2.0
#: Cap on the least-squares iterations of the scales (a few suffice: the problem is nearly linear).
MAX_ITERATIONS = 200


@dataclass(frozen=True)
class Curve:
    """One table as arrays: θ (rad), p and σ (sr⁻¹), the measured mask and its ends (rad)."""

    theta: np.ndarray
    values: np.ndarray
    sigma: np.ndarray
    measured: np.ndarray
    lo: float
    hi: float


def as_curve(table: PhaseFunctionTable, name: str) -> Curve:
    """The arrays of ``table``, refused when it has no σ, no measured angle, or σ ≤ 0 where measured."""
    if table.sigma is None:
        raise ValueError(f"{name}: channel {table.channel.value} has no sigma; an inverse-variance combination needs one")
    theta = table.theta_array()
    values = table.values_array()
    sigma = np.asarray(table.sigma, dtype=np.float64)
    measured = np.ones(theta.size, bool) if table.measured is None else np.asarray(table.measured, bool)
    if not measured.any():
        raise ValueError(f"{name}: channel {table.channel.value} has no measured angle")
    bad = measured & ~(sigma > 0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name}: channel {table.channel.value} sigma[{i}] = {sigma[i]!r} at θ = "
                         f"{math.degrees(theta[i]):.3g}° is not positive; the weights 1/σ² need σ > 0")
    idx = np.flatnonzero(measured)
    return Curve(theta, values, sigma, measured, float(theta[idx[0]]), float(theta[idx[-1]]))


def on_grid(c: Curve, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Values and σ of ``c`` on ``grid`` (log-linear in θ for p, σ/p carried along)."""
    if c.theta.size == grid.size and np.array_equal(c.theta, grid):
        return c.values, c.sigma
    floor = np.max(c.values) * 1e-300 + 1e-300
    logv = np.interp(grid, c.theta, np.log(np.maximum(c.values, floor)))
    rel = np.interp(grid, c.theta, c.sigma / np.maximum(c.values, floor))
    v = np.exp(logv)
    return v, rel * v


def measured_on_grid(c: Curve, grid: np.ndarray) -> np.ndarray:
    """The measured mask of ``c`` on ``grid``: the table's own mask, or its measured interval."""
    if c.theta.size == grid.size and np.array_equal(c.theta, grid):
        return c.measured
    return (grid >= c.lo - 1e-12) & (grid <= c.hi + 1e-12)


def mean_cosine(theta: np.ndarray, values: np.ndarray) -> float:
    """g = ∫cos θ p dω / ∫p dω by the trapezoid rule in cos θ."""
    mu = np.cos(theta)
    f = mu * values
    num = float(np.sum(0.5 * (f[1:] + f[:-1]) * (mu[:-1] - mu[1:])))
    den = float(np.sum(0.5 * (values[1:] + values[:-1]) * (mu[:-1] - mu[1:])))
    return float(np.clip(num / den, -1.0, 1.0)) if den > 0 else 0.0


def _solid_angle_weights(theta: np.ndarray) -> np.ndarray:
    """w such that w @ p is the trapezoid ∫p dω over the grid (2π ∫ p d(−cos θ))."""
    mu = np.cos(theta)
    d = mu[:-1] - mu[1:]
    w = np.zeros(theta.size)
    w[:-1] += 0.5 * d
    w[1:] += 0.5 * d
    return 2 * math.pi * w


@dataclass(frozen=True)
class Combination:
    """The joint combination of one channel.

    ``theta_range`` is the union of the rigs' measured ranges (rad); ``n_measured`` its angles on the grid,
    ``n_common`` those measured by two rigs or more.  ``rig_scales[k]`` is aₖ: rig k's curve ≈ aₖ × the
    combined one over its measured range (1 = the same normalisation).  ``normalisation_scale`` is the
    factor that brought the fitted q to ∫q dω = 1, ``normalisation_rel_sigma`` that normalisation's relative
    σ (from the fill's σ), ``birge_ratio`` √(χ²/dof) of the fit (1 without two rigs on one angle).
    """

    table: PhaseFunctionTable
    theta_range: tuple[float, float]
    n_common: int
    normalisation_scale: float
    rigs: tuple[str, ...]
    n_measured: int = 0
    rig_scales: dict[str, float] = field(default_factory=dict)
    birge_ratio: float = 1.0
    chi2: float = 0.0
    dof: int = 0
    normalisation_rel_sigma: float = 0.0


def _profile_q(a: np.ndarray, vals: np.ndarray, weights: np.ndarray, union: np.ndarray) -> np.ndarray:
    """The best q for given scales a: per angle, q = Σ w a v / Σ w a²."""
    den = np.sum(weights * a[:, None] ** 2, axis=0)
    return np.where(union, np.sum(weights * a[:, None] * vals, axis=0) / np.where(union, den, 1.0), 0.0)


def _fit_scales(vals: np.ndarray, weights: np.ndarray, level_weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(a, q) minimising Σ w (v − a q)² + Σₖ (aₖ − 1)² / sₖ² (``level_weights`` = 1/sₖ²).

    The second sum is each rig's own level with its σ: it fixes the overall level of q, which the
    first sum leaves free (only the products aₖ·q are data).  q is profiled out (variable projection),
    so the least-squares problem is in the K scales alone, solved in log aₖ (scales stay positive)."""
    from scipy.optimize import least_squares

    union = weights.sum(axis=0) > 0
    sw = np.sqrt(weights)
    sl = np.sqrt(level_weights)

    def residuals(log_a: np.ndarray) -> np.ndarray:
        a = np.exp(log_a)
        q = _profile_q(a, vals, weights, union)
        return np.concatenate([(sw * (vals - a[:, None] * q[None, :])).ravel(), sl * (a - 1.0)])

    fit = least_squares(residuals, np.zeros(vals.shape[0]), method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14,
                        max_nfev=MAX_ITERATIONS * (vals.shape[0] + 1))
    a = np.exp(fit.x)
    return a, _profile_q(a, vals, weights, union)


def _end_fill(side: np.ndarray, ends: Sequence[float], end: float, vals: np.ndarray, sigs: np.ndarray,
              a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The fill on the angles ``side`` from the rigs whose measured range reaches ``end``."""
    chosen = [k for k, e in enumerate(ends) if abs(e - end) <= 1e-12]
    v = np.mean([vals[k, side] / a[k] for k in chosen], axis=0)
    s = np.sqrt(np.mean([(sigs[k, side] / a[k]) ** 2 for k in chosen], axis=0))
    return v, s


def one_channel_curves(tables: Mapping[str, PhaseFunctionTable]) -> tuple[tuple[str, ...], Channel, list[Curve]]:
    """(names, the channel, their curves) of several rigs' tables of one channel; refused when there is no
    table or they mix channels."""
    if not tables:
        raise ValueError("tables is empty: nothing to combine")
    names = tuple(tables)
    channels = {t.channel for t in tables.values()}
    if len(channels) != 1:
        raise ValueError(f"tables mix channels {sorted(c.value for c in channels)}; combine one channel at a time")
    return names, next(iter(channels)), [as_curve(tables[n], n) for n in names]


def _level_sigma(table: PhaseFunctionTable) -> float:
    """A table's level σ (relative); one without it (older results) counts as known to :data:`UNKNOWN_LEVEL`."""
    s = table.level_rel_sigma
    return float(s) if s is not None and s > 0 else UNKNOWN_LEVEL


def _fill_and_normalise(theta: np.ndarray, union: np.ndarray, q: np.ndarray, sigma: np.ndarray, curves: Sequence[Curve],
                        vals: np.ndarray, sigs: np.ndarray, a: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, float, float, float]:
    """(values, σ, fill scale, overall scale, level σ from the fill) of the combined curve on the sphere.

    The measured union keeps the level the rigs' own levels gave it; the fill beyond it (from the
    rig(s) that measured up to each end) is scaled so that ∫p dω = 1.  When that needs the fill scaled
    beyond [1/MAX_FILL_SCALE, MAX_FILL_SCALE] (the rigs' levels and the fill's mass disagree), the
    whole curve is renormalised instead, and its level then rests on the fill: its relative σ is the
    fill's σ over the fill's solid angle."""
    values, sigma = q.copy(), sigma.copy()
    idx = np.flatnonzero(union)
    below, above = theta < theta[idx[0]] - 1e-12, theta > theta[idx[-1]] + 1e-12
    for side, ends, end, edge in ((below, [c.lo for c in curves], min(c.lo for c in curves), idx[0]),
                                  (above, [c.hi for c in curves], max(c.hi for c in curves), idx[-1])):
        if side.any():
            v, s = _end_fill(side, ends, end, vals, sigs, a)
            values[side] = v
            # a fill is at least as uncertain, relatively, as the measurement where it starts
            sigma[side] = np.maximum(s, v * sigma[edge] / max(values[edge], 1e-300))
    gaps = ~union & ~below & ~above  # angles inside the union that no rig measured
    if gaps.any():
        values[gaps] = np.exp(np.interp(theta[gaps], theta[union], np.log(np.maximum(values[union], 1e-300))))
        sigma[gaps] = values[gaps] * np.interp(theta[gaps], theta[union], sigma[union] / np.maximum(values[union], 1e-300))
    if not (theta[0] <= 1e-9 and theta[-1] >= math.pi - 1e-9):
        return values, sigma, 1.0, 1.0, 0.0
    w = _solid_angle_weights(theta)
    m_union, m_fill = float(w[union] @ values[union]), float(w[~union] @ values[~union])
    fill_scale = (1.0 - m_union) / m_fill if m_fill > 0 else math.inf
    if 1.0 / MAX_FILL_SCALE <= fill_scale <= MAX_FILL_SCALE:
        values[~union] *= fill_scale
        sigma[~union] *= fill_scale
        return values, sigma, fill_scale, 1.0, 0.0
    total = m_union + m_fill
    if not (total > 0 and math.isfinite(total)):
        raise ValueError(f"the combination integrates to {total!r}")
    fill_level = float(w[~union] @ sigma[~union]) / total
    return values / total, sigma / total, 1.0, 1.0 / total, fill_level


def joint_combination(tables: Mapping[str, PhaseFunctionTable], *, grid: np.ndarray | None = None) -> Combination:
    """The joint fit of one channel measured by several rigs (see the module's docstring).

    Args:
        tables: rig id → its table of the channel (θ rad, p sr⁻¹, σ sr⁻¹, measured mask).
        grid: output θ grid (rad); the first table's grid when None.  A grid spanning [0, π] is
            normalised to ∫p dω = 1.

    Raises:
        ValueError: no table, mixed channels, a table without σ or with σ ≤ 0 where measured, or fewer
            than :data:`MIN_MEASURED` measured angles in the union.
    """
    names, channel, curves = one_channel_curves(tables)
    theta = curves[0].theta if grid is None else np.asarray(grid, dtype=np.float64)
    vals = np.empty((len(curves), theta.size))
    sigs = np.empty_like(vals)
    meas = np.zeros(vals.shape, bool)
    for k, c in enumerate(curves):
        vals[k], sigs[k] = on_grid(c, theta)
        meas[k] = measured_on_grid(c, theta)
    union: np.ndarray = np.asarray(meas.any(axis=0), bool)
    if int(union.sum()) < MIN_MEASURED:
        raise ValueError(f"channel {channel.value}: the rigs measured {int(union.sum())} angles of the grid; at "
                         f"least {MIN_MEASURED} are needed")
    levels = np.array([_level_sigma(tables[n]) for n in names])
    # weights of the shapes: each σ without its level part, which the free scales aₖ take up
    stat = np.sqrt(np.maximum(sigs**2 - (vals * levels[:, None]) ** 2, (STAT_FLOOR * sigs) ** 2))
    weights = np.where(meas, 1.0 / np.where(meas, stat, 1.0) ** 2, 0.0)
    count = meas.sum(axis=0)
    a, q = _fit_scales(vals, weights, 1.0 / levels**2)
    chi2 = float(np.sum(weights * (vals - a[:, None] * q[None, :]) ** 2))
    dof = int(meas.sum()) - int(union.sum()) - (len(curves) - 1)
    birge = math.sqrt(chi2 / dof) if dof > 0 and int((count >= 2).sum()) >= MIN_OVERLAP else 1.0
    sigma = np.where(union, 1.0 / np.sqrt(np.maximum(np.sum(weights * a[:, None] ** 2, axis=0), 1e-300)), 0.0)
    sigma = sigma * max(1.0, birge)
    level = 1.0 / math.sqrt(float(np.sum(1.0 / levels**2)))
    idx = np.flatnonzero(union)
    lo, hi = float(theta[idx[0]]), float(theta[idx[-1]])
    values, sigma, fill_scale, scale, fill_level = _fill_and_normalise(theta, union, q, sigma, curves, vals, sigs, a)
    level = max(level, fill_level)
    sigma[union] = np.hypot(sigma[union], values[union] * level)
    if not (np.all(np.isfinite(values)) and np.all(np.isfinite(sigma))):
        raise ValueError(f"channel {channel.value}: the combination is not finite")
    norm_rel = level
    rig_scales = {n: float(a[k] / scale) for k, n in enumerate(names)}
    table = PhaseFunctionTable(
        channel=channel, theta=theta.tolist(), values=values.tolist(), sigma=sigma.tolist(), measured=union.tolist(),
        g=mean_cosine(theta, values), level_rel_sigma=norm_rel,
        provenance=Provenance(
            source="combination",
            method="joint-fit",
            parameters={
                "rigs": list(names),
                "theta_range": [lo, hi],
                "normalisation_scale": scale,
                "fill_scale": fill_scale,
                "level_rel_sigma": norm_rel,
                "rig_scales": rig_scales,
                "birge_ratio": birge,
                "chi2": chi2,
                "dof": dof,
                "algorithm_versions": sorted({(t.provenance.algorithm_version or "?") for t in tables.values()
                                              if t.provenance is not None}),
            },
        ),
    )
    return Combination(table=table, theta_range=(lo, hi), n_common=int((count >= 2).sum()), normalisation_scale=scale,
                       rigs=names, n_measured=int(union.sum()), rig_scales=rig_scales, birge_ratio=birge, chi2=chi2,
                       dof=dof, normalisation_rel_sigma=norm_rel)


__all__ = ["MIN_MEASURED", "MIN_OVERLAP", "Combination", "Curve", "as_curve", "joint_combination", "mean_cosine",
           "measured_on_grid", "one_channel_curves", "on_grid"]
