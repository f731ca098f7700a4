"""Phase-function models: Henyey–Greenstein, two-lobe HG, tabulated, Mie; grids, specs and fits.

Conventions (docs/physics.md §1): angles θ in radians, μ = cosθ, p(θ) in sr⁻¹ with ∫ p dω = 1 over the
unit sphere (the paper's 4π convention is p_paper = 4π·p).

The package, one responsibility a module:

* :mod:`.models` — the :class:`PhaseModel` protocol, :class:`HenyeyGreenstein`, :class:`TwoLobeHG`
  and :class:`TabulatedPhase` (log-linear in μ, exactly normalised);
* :mod:`.mie` — :class:`MiePhase` (spheres, optionally log-normal sizes), :func:`mie_rgb` and the
  channel wavelengths :data:`CHANNEL_WAVELENGTHS_NM`;
* :mod:`.grids` — :func:`phase_grid` / :func:`grid_for`, θ grids refined at the peak;
* :mod:`.spec` — the one reader of phase specs (:func:`parse_phase_spec`) and the one coercer of
  whatever stands for a phase function (:func:`coerce_phase`, :func:`phase_per_channel`), with
  :data:`CHANNELS`;
* :mod:`.fit` — the log-space fits :func:`fit_hg`, :func:`fit_two_lobe_hg`, :func:`fit_best` → :class:`PhaseFit`;
* :mod:`._base` — constants, cancellation-free angle conversions and argument checks they share.

Every model follows :class:`PhaseModel`: ``pdf(theta)``, ``pdf_mu(mu)``, ``mean_cosine()``,
``sampling_table(n)`` (μ = F⁻¹(u) at u = linspace(0, 1, n), increasing, in [−1, 1]),
``to_table(theta)``, ``spec()`` (a string that :func:`parse_phase_spec` turns back into an equal
model) and the attribute ``name``.  All four concrete models also offer ``cap_mass(x)``, the exact
probability that 1 − μ < x (the CDF behind their sampling tables, handy for χ² tests).

Numerics.  Forward peaks with g up to 0.999 have a width of ~(1−g)²/(2g) ≈ 5e-7 in 1 − μ, so
everything near the peak is computed in x = 1 − μ = 2 sin²(θ/2) (and y = 1 + μ = 2 cos²(θ/2) near
the backward direction), never as 1 − cosθ, which would lose all digits there.
"""

from __future__ import annotations

from ._base import DEFAULT_GRID_N, DEFAULT_SAMPLING_N, FOUR_PI, TWO_PI, FloatArray
from .fit import PhaseFit, fit_best, fit_hg, fit_two_lobe_hg
from .grids import grid_for, phase_grid
from .mie import CHANNEL_WAVELENGTHS_NM, MiePhase, mie_rgb
from .models import HenyeyGreenstein, PhaseModel, TabulatedPhase, TwoLobeHG
from .spec import CHANNELS, coerce_phase, parse_phase_spec, phase_per_channel

__all__ = [
    "CHANNELS",
    "CHANNEL_WAVELENGTHS_NM",
    "DEFAULT_GRID_N",
    "DEFAULT_SAMPLING_N",
    "FOUR_PI",
    "TWO_PI",
    "FloatArray",
    "HenyeyGreenstein",
    "MiePhase",
    "PhaseFit",
    "PhaseModel",
    "TabulatedPhase",
    "TwoLobeHG",
    "coerce_phase",
    "fit_best",
    "fit_hg",
    "fit_two_lobe_hg",
    "grid_for",
    "mie_rgb",
    "parse_phase_spec",
    "phase_grid",
    "phase_per_channel",
]
