"""From RAW frames to per-channel non-parametric phase functions (docs/physics.md §3–4).

Public interface (docs/architecture.md): :data:`ALGORITHM_VERSION`, :func:`extract_frame_set`,
:func:`plot_extraction`.

Pipeline (modules):

* ``frames``    — decode every input once (LibRaw / OpenImageIO / arrays), refuse bad input (corrupt or
  truncated RAW, all-dark, all-saturated, mismatched bracket, NaN), crop to the region of interest,
  subtract dark (or black per CFA colour), divide by the flat, merge a bracket into DN/s on the CFA
  mosaic: Σ DN / Σ t over unsaturated exposures, then t²/(σ_read² + x̂·t/gain) weights from that pilot
  when the rig's read noise and gain are known; samples above 90 % of full scale are left to shorter
  exposures, samples saturated in every exposure are masked.
* ``frontend``  — the front end that the screen-response calibration shares: beam centre (the rig's,
  or ``center``), region of interest and bin width, merge, radial profiles, the spot and the beam
  radius used, the lattice correction, the choice of bins; the extraction's own noise terms (spot
  shot/read noise, the centre's error) and the clear-water reference frame's profiles.
* ``center``    — beam centre: peak of a strided preview (no-beam check against the pixel noise), spot
  centroid, then a mean-shift centroid of the halo (green samples) that uses the radial symmetry.
* ``binning``   — radial profiles per channel from the CFA samples with ``np.bincount`` (count, Σv, Σv²
  per (channel, bin) key, row blocks on two threads); sample variance corrected for the radial ramp.
* ``spot``      — the unscattered spot as the frames show it: its edge (end of the steep drop) and its
  radius (second moment, halo and pixel size removed), used instead of the calibration's beam radius
  when that is unset or off by more than 15 % (flag ``beam_radius_measured``; ``beam_radius_unknown``
  when the spot is saturated in every exposure); per-channel spot levels; the inner bins rescaled from
  the channel's lattice samples to annulus averages (R and B sit on every other pixel).
* ``kernel``    — the exact single-scattering model as a matrix (hat functions in θ, slant
  attenuation, top-hat beam convolution, annulus averaging): bin means = K @ p.
* ``estimators``— ``paper`` (Eq. 8), ``exact`` (cos³θ), both a local-linear derivative over ±8 % of r;
  ``inverse``: non-negative Tikhonov solve of K p = Ē whitened by the bins' standard errors, prior on
  the second differences of p / p_ref in t = ln(θ + 0.02) (p_ref: the HG/2HG fit of a first solution,
  broadly adapted to it), weight by maximum marginal likelihood (``ExtractionOptions.regularisation_rule``:
  'evidence' default, 'gcv', 'discrepancy'); 1σ from the posterior covariance, widened by χ²/dof > 1.
* ``coverage``  — measured range from the data (core, saturation, screen, frame); HG and 2HG fits in
  log space, Akaike-weighted fill of the unmeasured range matched to the data at each boundary;
  ∫p dω = 1 with the fill; the scale's 1σ (statistics, model spread, boundary mismatch, ≥ 3 % of the
  filled mass) is part of every sample's σ.
* ``estimate``  — one channel's estimate as an outcome: an estimator on the selected bins, mapped to
  the output grid, filled and normalised, with its table and diagnostics (``linalg``: interpolation
  matrix).
* ``normalisation`` — the absolute scale: beam normalisation when a bracket recorded the spot
  unsaturated (spot power minus the modelled halo under it, from the spot shape of all CFA samples
  times each channel's level, so that a sparse channel's lattice does not decide it; with caller-given
  coefficients it replaces the sphere scale, ``ExtractionOptions.normalisation`` = 'auto' | 'beam' | 'sphere'),
  coefficients from a clear-water reference frame, the last guard of ∫p dω = 1.
* ``channel``   — one channel in order: bins, estimate, reference coefficients, the multiple-scattering
  decision and correction.
* ``core``      — :func:`extract_frame_set`: decode, front end, every channel, normalisation, result.
* ``ms``        — multiple-scattering correction with the photon tracer (a subpackage: ``decision``,
  ``correct``, ``fit``, ``linearise``, ``fixed_point``, ``start``, ``tracer``, ``rounds``).  Default (``ms_method``
  'fit', inverse estimator): a Gauss–Newton fit of the whole model Ē = K x + M(x), each step the
  inverse solve of Ē − M(x_k) + J x_k = (K + J) x under the same prior, M and its Jacobian J from
  photon paths recorded by the float64 reference tracer and reweighted to the current curve (common
  random numbers; a retrace when the reweighting's effective sample size halves); traces from 1/8 of
  the final photons, ×4 as the steps reach the noise, the final count raised until it gives 250 000
  paths; parametric all-orders HG start for σs·L ≥ 1.5; converged below 0.5σ and 1 % rms on reused
  paths at the final count; then the measured range ends where the single scattering falls below 3×
  the noise of the data and of M (1 % of M for the model).  'fixed_point' (and the derivative
  estimators): the earlier relaxed iteration, subtract E_ms and re-estimate.  Non-convergence is an
  error flag with widened σ.
* ``quality``, ``plot`` — flags and the figure.

The estimator tuning is typed on :class:`~phasecat.schemas.ExtractionOptions` (an unknown name is
refused with the nearest valid one): ``regularisation_rule`` ('evidence' | 'gcv' | 'discrepancy'),
``normalisation`` ('auto' | 'beam' | 'sphere'; None: 'auto' with given σt, σs, else 'sphere'),
``ms_method`` ('fit' | 'fixed_point'), ``ms_photons`` (400 000, 10³–10⁹), ``ms_seed`` (1),
``ms_final_photons`` (None: 4 × ``ms_photons``), ``ms_max_iterations`` (16, 1–1000), ``ms_max_ratio``
(None: keep every bin; else drop bins where E_ms exceeds that multiple of E1).
"""

from __future__ import annotations

from .core import ALGORITHM_VERSION, extract_frame_set
from .ms import MsRound
from .plot import plot_extraction

__all__ = ["ALGORITHM_VERSION", "MsRound", "extract_frame_set", "plot_extraction"]
