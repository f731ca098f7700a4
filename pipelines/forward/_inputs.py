"""Input checks of the forward model: medium coefficients, beam radius, screen radii, phase specs.

Every error names the argument, its value and its unit (mm, mm⁻¹), so that a wrong call says which
number to fix.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validation import finite_number
from ..phase import PhaseModel, coerce_phase

FloatArray = NDArray[np.float64]


def check_medium(depth_mm: Any, sigma_t: Any, sigma_s: Any | None, power: Any) -> tuple[float, float, float, float]:
    """The slab as floats (L, σt, σs, P0), refusing a non-physical medium.

    Parameters
    ----------
    depth_mm : float
        Liquid depth L, mm, > 0.
    sigma_t : float
        Extinction coefficient σt, mm⁻¹, ≥ 0.
    sigma_s : float or None
        Scattering coefficient σs, mm⁻¹, 0 ≤ σs ≤ σt (albedo ≤ 1); None: not checked, 0 returned.
    power : float
        Beam power P0 (any unit of power), ≥ 0.

    Returns
    -------
    tuple of float
        (L in mm, σt in mm⁻¹, σs in mm⁻¹, P0).
    """
    L = finite_number("depth_mm", depth_mm, "mm")
    if L <= 0:
        raise ValueError(f"depth_mm = {depth_mm!r} must be > 0 (mm)")
    st = finite_number("sigma_t", sigma_t, "mm⁻¹")
    if st < 0:
        raise ValueError(f"sigma_t = {sigma_t!r} must be ≥ 0 (mm⁻¹)")
    ss = 0.0
    if sigma_s is not None:
        ss = check_scattering(sigma_s)
        if ss > st * (1.0 + 1e-12):
            raise ValueError(f"sigma_s = {sigma_s!r} mm⁻¹ exceeds sigma_t = {sigma_t!r} mm⁻¹ (albedo > 1)")
    return L, st, ss, check_power(power)


def check_scattering(sigma_s: Any) -> float:
    """σs as a float, mm⁻¹, finite and ≥ 0 (no comparison with σt: a kernel may be built per unit σs)."""
    ss = finite_number("sigma_s", sigma_s, "mm⁻¹")
    if ss < 0:
        raise ValueError(f"sigma_s = {sigma_s!r} must be ≥ 0 (mm⁻¹)")
    return ss


def check_power(power: Any) -> float:
    """Beam power P0 as a float, finite and ≥ 0."""
    P = finite_number("power", power, "beam power")
    if P < 0:
        raise ValueError(f"power = {power!r} must be ≥ 0")
    return P


def check_radii(r_mm: ArrayLike, beam_radius: float) -> FloatArray:
    """Screen radii r, mm, as float64: finite, ≥ 0, and > 0 for a pencil beam (``beam_radius`` = 0 mm)."""
    r = np.asarray(r_mm, dtype=np.float64)
    bad = ~np.isfinite(r)
    if np.any(bad):
        raise ValueError(f"r_mm contains a non-finite value ({r[bad].ravel()[0]!r})")
    if r.size and r.min() < 0:
        raise ValueError(f"r_mm = {r.min()!r} is negative (mm); r is a distance from the beam axis")
    if beam_radius == 0 and r.size and r.min() == 0:
        raise ValueError("r_mm contains 0: the pencil-beam E1 diverges like 1/r on the axis; "
                         "give beam_radius_mm > 0 or use single_scattering_kernel for bin averages")
    return r


def check_beam(beam_radius_mm: Any) -> float:
    """Radius a of the uniform (top-hat) beam disc, mm, finite and ≥ 0 (0: a pencil beam)."""
    a = finite_number("beam_radius_mm", beam_radius_mm, "mm")
    if a < 0:
        raise ValueError(f"beam_radius_mm = {beam_radius_mm!r} must be ≥ 0 (mm)")
    return a


def check_phase(phase: Any) -> PhaseModel:
    """A phase model (p in sr⁻¹, ∫ p dω = 1), or the model a spec string such as ``"hg:0.9"`` names."""
    return coerce_phase(phase)


def screen_weight(response: Callable[[FloatArray], Any], theta: FloatArray) -> FloatArray:
    """T(θ) of a diffusing screen at incidence angles ``theta`` (radians), checked: finite, ≥ 0.

    Parameters
    ----------
    response : callable
        T(θ), dimensionless, 1 at normal incidence; called once with the whole array.
    theta : ndarray
        Incidence angles, radians (for single scattering, the scattering angle).

    Returns
    -------
    ndarray
        T at ``theta``, of the shape of ``theta``.
    """
    t = np.asarray(response(theta), dtype=np.float64)
    if t.shape != np.shape(theta) or not np.all(np.isfinite(t)) or np.any(t < 0):
        raise ValueError("screen_response must return finite values ≥ 0 of the shape of θ")
    return t
