"""Radial halo profiles: :class:`RadialProfile` tabulates a halo E(r) (a callable, bin means or
samples) as r·E(r) with its enclosed power, so that pixels next to a 1/r singularity get finite,
power-conserving values.

Lengths in mm, irradiance in beam-power units per mm².
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

#: A radial irradiance profile: a callable r_mm → E(r), or (r_edges, bin means) / (r, samples) arrays.
ProfileLike = Callable[[np.ndarray], np.ndarray] | tuple[np.ndarray, np.ndarray]

# Geometric radial grid for tabulating callables (evaluation nodes; a log-log spline between them)
# and the dense grid the spline is resampled on for fast linear interpolation of r·E(r).
_GRID_RATIO = 1.05
_DENSE_RATIO = 1.002


@dataclass(frozen=True, eq=False)
class RadialProfile:
    """A radial irradiance profile tabulated for fast evaluation.

    Stores r·E(r) on a grid (smooth even where E ∝ 1/r) and the enclosed power
    Φ(r) = 2π ∫₀ʳ r' E(r') dr', so that a sample point closer to the centre than
    its own cell radius ``a`` gets the cell's mean Φ(a)/(π a²) instead of a
    singular point value.
    """

    r: np.ndarray  # mm, increasing, r[0] = 0
    q: np.ndarray  # r·E(r), power/mm
    enclosed: np.ndarray  # Φ(r), power

    @classmethod
    def from_callable(
        cls,
        func: Callable[[np.ndarray], np.ndarray],
        *,
        r_min: float,
        r_max: float,
        ratio: float = _GRID_RATIO,
        breakpoints: Sequence[float] = (),
        finite_at_zero: bool = False,
        name: str = "profile",
    ) -> RadialProfile:
        """Tabulate ``func`` (r_mm → E) on a geometric grid from ``r_min`` to ``r_max`` (node ratio
        ``ratio``, refined around each radius in ``breakpoints`` where the profile has a kink, e.g. the
        beam radius), through a cubic spline in (ln r, ln E) — exact for power laws, so an expensive
        profile needs only ~200 evaluations for ~3e-5 relative accuracy.  Below ``r_min`` the profile
        continues as E = const (``finite_at_zero``: a finite beam) or as r·E = const (a pencil beam's 1/r).
        """
        if not (0 < r_min < r_max) or not math.isfinite(r_max):
            raise ValueError(f"{name}: need 0 < r_min < r_max, got {r_min!r}, {r_max!r}")
        if not ratio > 1:
            raise ValueError(f"{name}: ratio must be > 1, got {ratio!r}")
        n = int(math.ceil(math.log(r_max / r_min) / math.log(ratio))) + 1
        nodes = [np.geomspace(r_min, r_max, max(n, 2))]
        for b in breakpoints:
            if r_min < b < r_max:
                d = np.geomspace(1e-4, 0.3, 12)
                nodes.append(np.concatenate([b * (1 - d), [b], b * (1 + d)]))
        r = np.unique(np.clip(np.concatenate(nodes), r_min, r_max))
        e = np.asarray(func(r), dtype=np.float64)
        if e.shape != r.shape:
            raise ValueError(f"{name}: callable returned shape {e.shape} for {r.shape} radii")
        _check_profile_values(e, name)
        dense = np.geomspace(r_min, r_max, int(math.ceil(math.log(r_max / r_min) / math.log(_DENSE_RATIO))) + 1)
        dense = np.union1d(dense, r)
        if np.all(e > 0) and r.size >= 4:
            from scipy.interpolate import CubicSpline

            e_dense = np.exp(CubicSpline(np.log(r), np.log(e))(np.log(dense)))
        else:  # zeros: no logarithm; r·E linear is still exact for 1/r
            e_dense = np.interp(dense, r, r * e) / dense
        q0 = 0.0 if finite_at_zero else r_min * e[0]
        return cls._build(np.concatenate([[0.0], dense]), np.concatenate([[q0], dense * e_dense]))

    @classmethod
    def from_arrays(cls, r_in: np.ndarray, values: np.ndarray, *, name: str = "profile") -> RadialProfile:
        """(r_edges, bin means) with len(r) = len(values) + 1, or point samples with equal lengths.
        E is interpolated linearly between bin centres, constant inside the first bin, zero beyond."""
        r_arr = np.asarray(r_in, dtype=np.float64).ravel()
        v = np.asarray(values, dtype=np.float64).ravel()
        _check_profile_values(v, name)
        if not np.all(np.isfinite(r_arr)) or r_arr.size < 2 or np.any(np.diff(r_arr) <= 0) or r_arr[0] < 0:
            raise ValueError(f"{name}: radii must be finite, ≥ 0 and strictly increasing (mm)")
        if r_arr.size == v.size + 1:
            centres = 0.5 * (r_arr[1:] + r_arr[:-1])
            r_end = r_arr[-1]
        elif r_arr.size == v.size:
            centres, r_end = r_arr, r_arr[-1]
        else:
            raise ValueError(
                f"{name}: {r_arr.size} radii for {v.size} values; give edges (n + 1) or samples (n)"
            )
        r_nodes = np.concatenate([[0.0], centres, [r_end, r_end * (1 + 1e-12)]])
        e_nodes = np.concatenate([[v[0]], v, [v[-1], 0.0]])
        if centres[0] == 0.0:
            r_nodes, e_nodes = r_nodes[1:], e_nodes[1:]
        # Dense enough that r·E between nodes is represented by linear interpolation of E.
        r_fine = np.union1d(r_nodes, np.linspace(0.0, r_end, 4097))
        e_fine = np.interp(r_fine, r_nodes, e_nodes)
        return cls._build(r_fine, r_fine * e_fine)

    @classmethod
    def _build(cls, r: np.ndarray, q: np.ndarray) -> RadialProfile:
        enclosed = np.concatenate([[0.0], np.cumsum(np.pi * (q[1:] + q[:-1]) * np.diff(r))])
        return cls(r=r, q=q, enclosed=enclosed)

    def __call__(self, r_mm: np.ndarray, cell_radius_mm: float = 0.0) -> np.ndarray:
        """E(r) (r beyond the table → 0); inside ``cell_radius_mm`` the mean over that disc."""
        r_mm = np.asarray(r_mm)
        q = np.interp(r_mm, self.r, self.q, right=0.0)
        a = max(float(cell_radius_mm), float(self.r[1]) * 0.5)
        with np.errstate(divide="ignore", invalid="ignore"):
            e = q / r_mm
        inner = r_mm < a
        if np.any(inner):
            e = np.where(inner, self.power_within(a) / (np.pi * a * a), e)
        return e

    def power_within(self, r_mm: float) -> float:
        """Φ(r): power on the screen inside radius r (mm), exact for the piecewise-linear r·E."""
        r = float(r_mm)
        if r >= self.r[-1]:
            return float(self.enclosed[-1])
        k = max(0, int(np.searchsorted(self.r, r, side="right")) - 1)
        q_r = float(np.interp(r, self.r, self.q))
        return float(self.enclosed[k] + np.pi * (self.q[k] + q_r) * (r - self.r[k]))


def _check_profile_values(e: np.ndarray, name: str) -> None:
    bad = ~np.isfinite(e)
    if bad.any():
        raise ValueError(f"{name}: irradiance profile has {int(bad.sum())} non-finite value(s)")
    if (e < 0).any():
        raise ValueError(f"{name}: irradiance profile is negative (min {float(e.min())!r})")


def _as_profile(p: ProfileLike | RadialProfile, *, r_min: float, r_max: float, name: str) -> RadialProfile:
    if isinstance(p, RadialProfile):
        return p
    if isinstance(p, tuple) and len(p) == 2:
        return RadialProfile.from_arrays(p[0], p[1], name=name)
    if callable(p):
        return RadialProfile.from_callable(p, r_min=r_min, r_max=r_max, name=name)
    raise ValueError(f"{name}: profile must be a callable r_mm → E or (r, values) arrays, got {type(p).__name__}")
