"""Several rigs measuring one medium: their combination and their consistency.

Pure functions on :class:`~phasecat.schemas.PhaseFunctionTable` (θ in radians, p in sr⁻¹ with
∫p dω = 1, σ the per-angle standard deviation, ``measured`` the data mask).

* :func:`combine_tables` — the joint fit of :mod:`~phasecat.pipelines.combine`: one curve over the
  **union** of the rigs' measured ranges with a free scale per rig, σ from the fit (inflated by the
  Birge ratio when the rigs scatter more than their σ allow), the fill of the rig that measured widest
  beyond the union, normalised to ∫p dω = 1.
* :func:`rig_chi2` — χ² of one rig against the combination of others over their common range:
  Σ (pₖ − p̄)² / (σₖ² + σ̄²), dof = the number of angles compared.  Adjacent angles of one extraction
  are correlated (smoothness prior, shared normalisation), so χ²/dof of two consistent rigs scatters
  more than for independent samples; its mean stays ≤ 1 for consistent rigs because σ is the
  marginal standard deviation.
* :func:`check_consistency` — leave-one-out with iterative exclusion: each rig against the combination
  of the others; while at least ``min_rigs`` rigs remain and the worst exceeds the threshold, that rig is
  flagged and dropped from the combination, and the rest are compared again.  One wrong rig therefore
  cannot get a correct one flagged by pulling their combination towards itself.
* :func:`angle_scale` — the stretch s of the angle axis that best maps a rig's curve onto the others'
  (pₖ(θ) ≈ c·p̄(θ/s)), the small-angle picture θ ≈ r/L.
* :func:`geometry_scale` — the depth (or pixel-pitch) error itself, with its σ, from the exact geometry
  of the screen (see its docstring): a flagged rig whose disagreement it removes has a geometry error, and
  the reason says how large.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..schemas import CHANNELS, Channel, PhaseFunctionTable
from .combine import Combination, Curve, as_curve, joint_combination, on_grid, one_channel_curves

#: Angles in the common range needed for a comparison.
MIN_COMMON_ANGLES = 5


def _common_range(curves: Sequence[Curve]) -> tuple[float, float]:
    return max(c.lo for c in curves), min(c.hi for c in curves)


@dataclass(frozen=True)
class _Combined:
    channel: Channel
    names: tuple[str, ...]
    theta: np.ndarray
    values: np.ndarray
    sigma: np.ndarray
    common: np.ndarray
    lo: float
    hi: float


def _combine(tables: Mapping[str, PhaseFunctionTable], grid: np.ndarray | None) -> _Combined:
    names, channel, curves = one_channel_curves(tables)
    theta = curves[0].theta if grid is None else np.asarray(grid, dtype=np.float64)
    lo, hi = _common_range(curves)
    in_common = (theta >= lo - 1e-12) & (theta <= hi + 1e-12)
    if int(in_common.sum()) < MIN_COMMON_ANGLES:
        ranges = ", ".join(f"{n}: {math.degrees(c.lo):.2f}–{math.degrees(c.hi):.2f}°" for n, c in zip(names, curves,
                                                                                                      strict=True))
        raise ValueError(f"channel {channel.value}: the measured ranges ({ranges}) share {int(in_common.sum())} angles; "
                         f"at least {MIN_COMMON_ANGLES} are needed")
    vals = np.empty((len(curves), theta.size))
    sigs = np.empty_like(vals)
    for k, c in enumerate(curves):
        vals[k], sigs[k] = on_grid(c, theta)
    # Outside the common range a rig's fill may carry σ = 0 (model, not data): floor it so weights stay finite.
    tiny = np.maximum(sigs, 1e-6 * np.maximum(vals, 1e-300))
    w = 1.0 / tiny**2
    mean = np.sum(w * vals, axis=0) / np.sum(w, axis=0)
    sigma = 1.0 / np.sqrt(np.sum(w, axis=0))
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(sigma))):
        raise ValueError(f"channel {channel.value}: the combination is not finite")
    return _Combined(channel, names, theta, mean, sigma, in_common, lo, hi)


def combine_tables(
    tables: Mapping[str, PhaseFunctionTable],
    *,
    grid: np.ndarray | None = None,
) -> Combination:
    """One channel measured by several rigs, as one curve: :func:`~phasecat.pipelines.combine.joint_combination`
    (a joint fit with a free scale per rig over the union of their measured ranges)."""
    return joint_combination(tables, grid=grid)


@dataclass(frozen=True)
class Chi2:
    chi2: float
    dof: int
    theta_range: tuple[float, float]

    @property
    def per_dof(self) -> float:
        return self.chi2 / self.dof if self.dof else 0.0


def rig_chi2(table: PhaseFunctionTable, others: Mapping[str, PhaseFunctionTable], *, name: str = "rig") -> Chi2:
    """χ² of ``table`` against the inverse-variance combination of ``others`` over their common range.

    The combination is not renormalised here: each curve is already normalised, and rescaling would
    hide a normalisation disagreement.
    """
    comb = _combine(others, table.theta_array())
    mine = as_curve(table, name)
    lo, hi = max(comb.lo, mine.lo), min(comb.hi, mine.hi)
    th = mine.theta
    sel = (th >= lo - 1e-12) & (th <= hi + 1e-12)
    if int(sel.sum()) < MIN_COMMON_ANGLES:
        raise ValueError(f"{name}: channel {table.channel.value} shares {int(sel.sum())} measured angles with the "
                         f"other rigs; at least {MIN_COMMON_ANGLES} are needed")
    other_v = comb.values[sel]
    other_s = comb.sigma[sel]
    z2 = (mine.values[sel] - other_v) ** 2 / (mine.sigma[sel] ** 2 + other_s**2)
    return Chi2(chi2=float(np.sum(z2)), dof=int(sel.sum()), theta_range=(lo, hi))


def angle_scale(
    table: PhaseFunctionTable,
    others: Mapping[str, PhaseFunctionTable],
    *,
    bounds: tuple[float, float] = (0.8, 1.25),
) -> tuple[float, float]:
    """The stretch s and the χ²/dof after it: ``table``'s p(θ) ≈ c·p̄(θ/s), c profiled out.

    Compared over ``table``'s measured angles whose θ/s lies in the others' common range.
    """
    from scipy.optimize import minimize_scalar

    comb = _combine(others, None)
    ref_t, ref_v = comb.theta, comb.values
    ref_rel = comb.sigma / np.maximum(ref_v, 1e-300)
    lo, hi = comb.lo, comb.hi
    mine = as_curve(table, "rig")

    def cost(log_s: float) -> tuple[float, int]:
        s = math.exp(log_s)
        src = mine.theta / s
        sel = mine.measured & (src >= lo) & (src <= hi)
        n = int(sel.sum())
        if n < MIN_COMMON_ANGLES:
            return 1e300, n
        r = np.exp(np.interp(src[sel], ref_t, np.log(np.maximum(ref_v, 1e-300))))
        rs = np.interp(src[sel], ref_t, ref_rel) * r
        y, sy = mine.values[sel], mine.sigma[sel]
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            # scale c by weighted least squares (the data's σ), then χ² with both curves' σ
            c = float(np.sum(y * r / sy**2) / np.sum(r * r / sy**2))
            var = sy**2 + (c * rs) ** 2
            chi2 = float(np.sum((y - c * r) ** 2 / var)) / n
        return (chi2 if math.isfinite(chi2) else 1e300), n

    res = minimize_scalar(lambda x: cost(x)[0], bounds=(math.log(bounds[0]), math.log(bounds[1])),
                          method="bounded", options={"xatol": 1e-4})
    return math.exp(float(res.x)), float(cost(float(res.x))[0])


@dataclass(frozen=True)
class GeometryScale:
    """A rig's curve explained by a wrong depth or pixel pitch: tan θ_true = a·tan θ_rig.

    ``error`` is the fractional error of the rig's calibration value under that hypothesis (depth: the
    rig's depth_mm is (1 + error) × the true one, error = a − 1; pitch: its pixel_pitch_mm is
    (1 + error) × the true one, error = 1/a − 1), ``sigma`` its standard deviation (Δχ² = 1 of the fit,
    the scale c profiled out), ``chi2_per_dof`` the misfit left, ``n`` the angles compared."""

    hypothesis: str
    a: float
    sigma_a: float
    chi2_per_dof: float
    n: int

    @property
    def error(self) -> float:
        return self.a - 1.0 if self.hypothesis == "depth" else 1.0 / self.a - 1.0

    @property
    def sigma(self) -> float:
        return self.sigma_a if self.hypothesis == "depth" else self.sigma_a / self.a**2


def geometry_scale(
    table: PhaseFunctionTable,
    others: Mapping[str, PhaseFunctionTable],
    *,
    hypothesis: str = "depth",
    depth_mm: float | None = None,
    sigma_t: float | None = None,
    bounds: tuple[float, float] = (0.8, 1.25),
) -> GeometryScale:
    """How far ``table``'s rig is off in depth (or pixel pitch), fitted with the screen's exact geometry.

    A screen radius r is seen at tan θ = r/L from the entry face.  The extraction reads p(θ) where light
    scattered at the entry face lands (r = L·tan θ: r·E₁(r) = ∫ from atan(r/L) of σs·cos θ·p(θ)·e^(−σt·path) dθ,
    so −d(r·E₁)/dr at r picks p(atan(r/L)) out), with the irradiance's cos³θ/L² and the slant attenuation
    e^(−σt·L/cos θ).  A rig whose depth_mm states L' = a·L for the true L (or whose pixel pitch is 1/a
    times the true one, L' = L) therefore reports, at its angle θ' with tan θ = a·tan θ',

        p'(θ') = c · p(θ) · (cos θ / cos θ')³ · exp(σt·(L'/cos θ' − L/cos θ))

    (the constant c absorbs L'/L, the area of a pixel and the normalisation).  The fit maps the others'
    combination p̄ through this for each a, profiles c out by weighted least squares and minimises χ² with
    both curves' σ; σ(a) is where χ² rises by 1.  ``depth_mm`` (the rig's L') and ``sigma_t`` (mm⁻¹) give
    the attenuation term; without them it is left out (it matters at the 0.3 % level for σt·L = 0.4).
    """
    from scipy.optimize import minimize_scalar

    if hypothesis not in ("depth", "pitch"):
        raise ValueError(f"hypothesis = {hypothesis!r} must be 'depth' or 'pitch'")
    comb = _combine(others, None)
    log_ref = np.log(np.maximum(comb.values, 1e-300))
    ref_rel = comb.sigma / np.maximum(comb.values, 1e-300)
    mine = as_curve(table, "rig")
    st_l = 0.0 if depth_mm is None or sigma_t is None else float(sigma_t) * float(depth_mm)

    def chi2(log_a: float) -> tuple[float, int]:
        a = math.exp(log_a)
        src = np.arctan(a * np.tan(np.minimum(mine.theta, 0.5 * math.pi - 1e-9)))
        sel = mine.measured & (src >= comb.lo) & (src <= comb.hi) & (mine.theta < 0.5 * math.pi)
        n = int(sel.sum())
        if n < MIN_COMMON_ANGLES:
            return 1e300, n
        t, ts = mine.theta[sel], src[sel]
        true_l = st_l / a if hypothesis == "depth" else st_l  # σt·L of the true depth
        r = np.exp(np.interp(ts, comb.theta, log_ref)) * (np.cos(ts) / np.cos(t)) ** 3 \
            * np.exp(st_l / np.cos(t) - true_l / np.cos(ts))
        rs = np.interp(ts, comb.theta, ref_rel) * r
        y, sy = mine.values[sel], mine.sigma[sel]
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            c = float(np.sum(y * r / sy**2) / np.sum(r * r / sy**2))
            total = float(np.sum((y - c * r) ** 2 / (sy**2 + (c * rs) ** 2)))
        return (total if math.isfinite(total) else 1e300), n

    lo, hi = math.log(bounds[0]), math.log(bounds[1])
    res = minimize_scalar(lambda x: chi2(x)[0], bounds=(lo, hi), method="bounded", options={"xatol": 1e-6})
    x = float(res.x)
    best, n = chi2(x)
    # σ of ln a from the curvature of χ² (Δχ² = 1), by a central difference a step of 0.1 % wide
    h = 1e-3
    curvature = (chi2(x + h)[0] - 2 * best + chi2(x - h)[0]) / h**2
    sigma_log = math.sqrt(2.0 / curvature) if curvature > 0 else math.inf
    a = math.exp(x)
    return GeometryScale(hypothesis=hypothesis, a=a, sigma_a=a * sigma_log, chi2_per_dof=best / max(n, 1), n=n)


@dataclass(frozen=True)
class RigGeometry:
    """What the geometry fit needs of a rig: its stated depth (mm) and σt per channel (mm⁻¹)."""

    depth_mm: float
    sigma_t: Mapping[Channel, float] = field(default_factory=dict)


@dataclass
class RigVerdict:
    rig: str
    chi2: float | None = None
    dof: int = 0
    channels: dict[Channel, Chi2] = field(default_factory=dict)
    flagged: bool = False
    reason: str = ""
    angle_scale: float | None = None
    chi2_per_dof_rescaled: float | None = None
    used_in_combination: bool = True
    depth_error: float | None = None
    depth_error_sigma: float | None = None
    pitch_error: float | None = None
    pitch_error_sigma: float | None = None

    @property
    def chi2_per_dof(self) -> float | None:
        return None if self.chi2 is None or self.dof == 0 else self.chi2 / self.dof


@dataclass(frozen=True)
class ConsistencyResult:
    """Per rig, its verdict; per channel, the combination of the rigs kept."""

    verdicts: dict[str, RigVerdict]
    combined: dict[Channel, Combination]
    threshold: float
    notes: tuple[str, ...] = ()

    @property
    def flagged(self) -> list[str]:
        return [r for r, v in self.verdicts.items() if v.flagged]


def _pooled(rig: str, curves: Mapping[str, Mapping[Channel, PhaseFunctionTable]], against: Sequence[str],
            channels: Sequence[Channel]) -> tuple[float, int, dict[Channel, Chi2]]:
    per: dict[Channel, Chi2] = {}
    for ch in channels:
        others = {o: curves[o][ch] for o in against if ch in curves[o]}
        if ch not in curves[rig] or not others:
            continue
        per[ch] = rig_chi2(curves[rig][ch], others, name=rig)
    return sum(c.chi2 for c in per.values()), sum(c.dof for c in per.values()), per


def _signed(name: str, error: float, sigma: float) -> str:
    side = "too large" if error >= 0 else "too small"
    return f"{name} ≈ {100 * abs(error):.1f} ± {100 * sigma:.1f} % {side}"


def _geometry_hint(v: RigVerdict) -> str:
    assert v.depth_error is not None and v.pitch_error is not None
    return (f"{_signed('depth_mm', v.depth_error, v.depth_error_sigma or 0.0)} or "
            f"{_signed('pixel_pitch_mm', v.pitch_error, v.pitch_error_sigma or 0.0)}")


def _pooled_error(fits: Sequence[GeometryScale]) -> tuple[float, float]:
    """The inverse-variance mean of the channels' errors and its σ."""
    w = np.array([1.0 / f.sigma**2 if f.sigma > 0 and math.isfinite(f.sigma) else 0.0 for f in fits])
    e = np.array([f.error for f in fits])
    if not w.sum() > 0:
        return float(np.median(e)), math.inf
    return float(np.sum(w * e) / w.sum()), float(w.sum() ** -0.5)


def _diagnose(v: RigVerdict, fits: dict[str, list[GeometryScale]], threshold: float) -> None:
    """The geometry fit's verdict on a flagged rig, into its fields and reason."""
    v.depth_error, v.depth_error_sigma = _pooled_error(fits["depth"])
    v.pitch_error, v.pitch_error_sigma = _pooled_error(fits["pitch"])
    v.angle_scale = float(1.0 / (1.0 + v.depth_error))  # the small-angle stretch: p ≈ c·p̄(θ/s)
    v.chi2_per_dof_rescaled = float(np.mean([f.chi2_per_dof for f in fits["depth"]]))
    per_dof = v.chi2_per_dof or 0.0
    significant = abs(v.depth_error) > 2 * (v.depth_error_sigma or 0.0) and abs(v.depth_error) > 0.005
    if significant and v.chi2_per_dof_rescaled < min(threshold, 0.5 * per_dof):
        v.reason += (f"; its curve matches the others once its geometry is rescaled (χ²/dof "
                     f"{v.chi2_per_dof_rescaled:.2f} after): a geometry error, {_geometry_hint(v)}")
    else:
        v.reason += (f"; rescaling its geometry does not explain it ({_geometry_hint(v)} fits best, χ²/dof "
                     f"{v.chi2_per_dof_rescaled:.2f} after): check the coefficients, the medium and the frames")


def check_consistency(
    curves: Mapping[str, Mapping[Any, PhaseFunctionTable]],
    *,
    threshold: float = 2.0,
    min_rigs: int = 3,
    geometry: Mapping[str, RigGeometry] | None = None,
) -> ConsistencyResult:
    """Inter-rig consistency of one medium and the combination of the rigs that pass.

    Args:
        curves: rig id → channel → that rig's table.
        threshold: a rig is flagged when its χ²/dof (all channels pooled) against the combination of
            the other (unflagged) rigs exceeds it.
        min_rigs: rigs needed to tell which one is wrong; with fewer, an inconsistent set flags every
            rig (the reason says so) and all are combined.
        geometry: rig id → its stated depth and σt per channel, for the attenuation term of the
            geometry diagnosis of a flagged rig (:func:`geometry_scale`); without it the term is left out.
    """
    if not curves:
        raise ValueError("curves is empty: no rig measured this medium")
    if not (threshold > 0 and math.isfinite(threshold)):
        raise ValueError(f"threshold = {threshold!r} must be a positive number")
    if min_rigs < 2:
        raise ValueError(f"min_rigs = {min_rigs!r} must be ≥ 2")
    data = {r: {Channel(c): t for c, t in chans.items()} for r, chans in curves.items()}
    channels = sorted({c for chans in data.values() for c in chans}, key=lambda c: CHANNELS.index(c.value))
    rigs = list(data)
    verdicts = {r: RigVerdict(rig=r) for r in rigs}
    notes: list[str] = []
    if len(rigs) == 1:
        verdicts[rigs[0]].reason = "only one rig measured this medium: no consistency check"
    active = list(rigs)
    while len(active) >= 2:
        scores = {r: _pooled(r, data, [o for o in active if o != r], channels) for r in active}
        worst = max(active, key=lambda r: scores[r][0] / max(scores[r][1], 1))
        chi2, dof, per = scores[worst]
        if dof == 0 or chi2 / dof <= threshold:
            for r in active:
                c2, d, p = scores[r]
                v = verdicts[r]
                v.chi2, v.dof, v.channels = c2, d, p
                v.reason = (f"consistent: χ²/dof = {c2 / d:.2f} ≤ {threshold:g} against "
                            f"{' + '.join(o for o in active if o != r)} over {d} angles")
            break
        if len(active) < min_rigs:
            for r in active:
                c2, d, p = scores[r]
                v = verdicts[r]
                v.chi2, v.dof, v.channels, v.flagged = c2, d, p, True
                v.reason = (f"inconsistent: χ²/dof = {c2 / d:.2f} > {threshold:g} against "
                            f"{' + '.join(o for o in active if o != r)}; with {len(active)} rigs left, at least "
                            f"{min_rigs} are needed to tell which is wrong")
            notes.append(f"rigs {', '.join(active)} disagree and none could be singled out; all are combined")
            break
        v = verdicts[worst]
        v.chi2, v.dof, v.channels, v.flagged, v.used_in_combination = chi2, dof, per, True, False
        active.remove(worst)
        v.reason = (f"inconsistent: χ²/dof = {chi2 / dof:.2f} > {threshold:g} against {' + '.join(active)} "
                    f"over {dof} angles")
    # Excluded rigs are reported against the final combination of the kept ones; every flagged rig is
    # diagnosed by the angle stretch that best explains its disagreement.
    for r in rigs:
        v = verdicts[r]
        if not v.flagged:
            continue
        if not v.used_in_combination:
            c2, d, p = _pooled(r, data, active, channels)
            v.chi2, v.dof, v.channels = c2, d, p
            v.reason = (f"inconsistent: χ²/dof = {c2 / max(d, 1):.2f} > {threshold:g} against "
                        f"{' + '.join(active)} over {d} angles")
        rig_geometry = (geometry or {}).get(r)
        fits: dict[str, list[GeometryScale]] = {"depth": [], "pitch": []}
        for ch in channels:
            others = {o: data[o][ch] for o in active if o != r and ch in data[o]}
            if ch in data[r] and others:
                st = None if rig_geometry is None else rig_geometry.sigma_t.get(ch)
                for hypothesis, found in fits.items():
                    found.append(geometry_scale(data[r][ch], others, hypothesis=hypothesis, sigma_t=st,
                                                depth_mm=None if rig_geometry is None else rig_geometry.depth_mm))
        if fits["depth"]:
            _diagnose(v, fits, threshold)
    used = [r for r in rigs if verdicts[r].used_in_combination]
    combined = {}
    for ch in channels:
        tabs = {r: data[r][ch] for r in used if ch in data[r]}
        if tabs:
            combined[ch] = combine_tables(tabs)
    return ConsistencyResult(verdicts=verdicts, combined=combined, threshold=threshold, notes=tuple(notes))


__all__ = [
    "MIN_COMMON_ANGLES",
    "Chi2",
    "Combination",
    "ConsistencyResult",
    "GeometryScale",
    "RigGeometry",
    "RigVerdict",
    "angle_scale",
    "check_consistency",
    "combine_tables",
    "geometry_scale",
    "rig_chi2",
]
