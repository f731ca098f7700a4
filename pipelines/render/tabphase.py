"""Phase functions as Mitsuba ``tabphase`` tables.

Mitsuba's ``tabphase`` takes p on a regular grid of μ = cosθ from −1 (first entry, backward) to +1
(last, forward), interpolates linearly in μ and normalises by the trapezoid rule; the orientation is
checked against Mitsuba's own ``hg`` in tests/unit/test_render.py.  A sharp forward peak needs a fine grid, so
the grid is doubled (1 025 … 262 145 points) until the mean cosine of what Mitsuba sees is within
``phase_tolerance``·(1 − g) of the model's.  A peak narrower than the finest grid can resolve is cut flat
at 8 grid cells and its excess mass f treated as unscattered light (delta-M scaling: σs′ = σs(1 − f),
σt′ = σt − σs f, which keeps the transport coefficient σs(1 − g)).  Catalogue tables are used as stored,
extrapolated parts (``measured`` False) included: they are what fills the sphere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from phasecat.pipelines.phase import coerce_phase

FloatArray = NDArray[np.float64]

#: Grid sizes of the tabphase table: 2^k + 1 from 1 025 to 262 145 points.
TAB_N_MIN = 1025
TAB_N_MAX = 262145
#: width of the flat top of a truncated forward peak, in grid cells
_TRUNCATION_CELLS = 8


@dataclass(frozen=True)
class Tabulation:
    """A phase function on Mitsuba's regular μ grid (−1 … +1), with what the tabulation cost in accuracy."""

    values: FloatArray  #: p(μ_i), sr⁻¹ up to scale, μ_i = linspace(−1, 1, n)
    g_model: float  #: mean cosine of the phase function as given
    g_table: float  #: mean cosine of the piecewise-linear table Mitsuba samples (after truncation)
    truncated_fraction: float  #: forward-peak mass f moved to the unscattered beam (0: none)
    transport_error: float  #: relative error of (1 − g)·(1 − f), i.e. of σs(1 − g), through the table

    @property
    def n(self) -> int:
        return int(self.values.size)

    def key(self) -> bytes:
        return self.values.tobytes()


def _linear_mean_cosine(mu: FloatArray, p: FloatArray) -> float:
    """Exact mean cosine of the piecewise-linear interpolant of p(μ) (what tabphase samples)."""
    d = np.diff(mu)
    pa, pb, ma, mb = p[:-1], p[1:], mu[:-1], mu[1:]
    m0 = float(np.sum(d * (pa + pb)) / 2.0)
    m1 = float(np.sum(d * (ma * (2.0 * pa + pb) + mb * (pa + 2.0 * pb))) / 6.0)
    return m1 / m0


def _cap_mass(model: Any, x: float) -> float:
    """Probability that 1 − μ < x, from the model's own CDF when it has one."""
    if hasattr(model, "cap_mass"):
        return float(np.asarray(model.cap_mass(np.array([x])))[0])
    xs = np.linspace(0.0, x, 4097)
    return float(2.0 * math.pi * np.trapezoid(model.pdf_mu(1.0 - xs), xs))


def tabulate_phase(
    phase: Any, *, tolerance: float = 1e-3, n_min: int = TAB_N_MIN, n_max: int = TAB_N_MAX
) -> Tabulation:
    """Tabulate ``phase`` for Mitsuba's ``tabphase`` on the coarsest grid that keeps σs(1 − g) within tolerance.

    ``phase``: a phase model (``phasecat.pipelines.phase``), a ``schemas.PhaseFunctionTable`` or a mapping with
    ``theta`` (rad) and ``values`` (sr⁻¹, any scale).  ``tolerance`` bounds |Δ(1 − g)| / (1 − g).
    """
    model = coerce_phase(phase, name="phase")
    tol = float(tolerance)
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f"tolerance = {tolerance!r} must be a positive number")
    g = float(model.mean_cosine())
    if not math.isfinite(g) or abs(g) > 1.0 + 1e-9:
        raise ValueError(f"phase mean cosine = {g!r} is not a finite number in [-1, 1]")
    one_minus_g = max(1.0 - g, 1e-12)
    n = int(n_min)
    while True:
        mu = np.linspace(-1.0, 1.0, n)
        p = np.asarray(model.pdf_mu(mu), dtype=np.float64)
        _check_values(p)
        g_tab = _linear_mean_cosine(mu, p)
        err = abs(g_tab - g) / one_minus_g
        if err <= tol or n >= n_max:
            break
        n = 2 * (n - 1) + 1
    if err <= tol:
        return Tabulation(p, g, g_tab, 0.0, err)
    # The peak is narrower than the finest grid: cut it flat, send its excess mass straight on.
    xc = _TRUNCATION_CELLS * 2.0 / (n - 1)
    pc = float(model.pdf_mu(np.array([1.0 - xc]))[0])
    f = max(0.0, _cap_mass(model, xc) - 2.0 * math.pi * pc * xc)
    f = min(f, 1.0 - 1e-9)
    pt = np.where(mu > 1.0 - xc, np.minimum(p, pc), p)
    g_tab = _linear_mean_cosine(mu, pt)
    # transport: σs′(1 − g′) = σs(1 − f)(1 − g′) should equal σs(1 − g)
    err = abs((1.0 - f) * (1.0 - g_tab) - one_minus_g) / one_minus_g
    return Tabulation(pt, g, g_tab, f, err)


def _check_values(p: FloatArray) -> None:
    bad = np.flatnonzero(~np.isfinite(p) | (p < 0))
    if bad.size:
        raise ValueError(f"phase function value {p[bad[0]]!r} at grid index {bad[0]} is not finite and ≥ 0")
    if not np.any(p > 0):
        raise ValueError("phase function is zero everywhere")


def _tabphase_string(values: FloatArray) -> str:
    scale = float(values.max())
    return ", ".join(f"{v:.9g}" for v in (values / scale))
