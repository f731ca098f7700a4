"""Multiple-scattering correction of one channel with the photon tracer.

Modules:

* ``decision``    — whether to correct: E_ms/E1 expected from σt·L, the albedo and g, against the noise.
* ``correct``     — :func:`correct_multiple_scattering`: the all-orders HG start of a thick medium, then
  one of the two methods below.
* ``fit``         — the default for the inverse estimator: a Gauss–Newton fit of Ē = K x + M(x) with
  Jacobians from reweighted photon paths.
* ``fixed_point`` — the relaxed iteration subtract E_ms, re-estimate (the derivative estimators, or
  ``ms_method`` 'fixed_point').
* ``start``       — steps both share: the parametric start, the estimate with E_ms subtracted.
* ``tracer``      — the scenes traced, E_ms on the profile's annuli, the kernel with the screen response.
* ``linearise``   — M(x) and its Jacobian J from recorded photon paths (for ``fit``).
* ``rounds``      — :class:`MsRound` progress reports and their tqdm bar.

Nothing here imports the extraction's orchestration (``..core``): the estimate is re-run through the
``channel_fn`` the caller hands in.
"""

from __future__ import annotations

from .correct import FINAL_PHOTON_FACTOR, MAX_MS_RATIO, THICK_START, correct_multiple_scattering
from .decision import expected_ms_fraction, ms_decision
from .fit import fit_multiple_scattering, parametric_outcome
from .fixed_point import MAX_REL_CHANGE, NOISE_FLOOR_REL_CHANGE, TOLERANCE_SIGMA, iterate_fixed_point
from .rounds import MsRound, RoundCallback, tqdm_rounds
from .start import parametric_start
from .tracer import simulate_ms_profile, single_scattering_kernel

__all__ = [
    "FINAL_PHOTON_FACTOR",
    "MAX_MS_RATIO",
    "MAX_REL_CHANGE",
    "NOISE_FLOOR_REL_CHANGE",
    "THICK_START",
    "TOLERANCE_SIGMA",
    "MsRound",
    "RoundCallback",
    "correct_multiple_scattering",
    "expected_ms_fraction",
    "fit_multiple_scattering",
    "iterate_fixed_point",
    "ms_decision",
    "parametric_outcome",
    "parametric_start",
    "simulate_ms_profile",
    "single_scattering_kernel",
    "tqdm_rounds",
]
