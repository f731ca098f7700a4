"""Mie phase functions of spheres (miepython), monodisperse or log-normal size distributions.

:class:`MiePhase` is one model at one vacuum wavelength; :meth:`MiePhase.for_channel` and
:func:`mie_rgb` give one model per camera channel at the representative wavelengths
:data:`CHANNEL_WAVELENGTHS_NM`.  Diameters in µm, wavelengths in nm, p in sr⁻¹ with ∫ p dω = 1.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.polynomial import legendre as _leg
from numpy.typing import ArrayLike

from .._validation import finite_number
from ._base import DEFAULT_GRID_N, FOUR_PI, TWO_PI, FloatArray, _angles_xy, _check_n, _fmt, _Frozen, _mu_xy
from .grids import _peak_width_c, phase_grid
from .models import _ModelMethods

#: Representative vacuum wavelengths of the camera channels, nm (used for per-channel Mie models).
CHANNEL_WAVELENGTHS_NM: dict[str, float] = {"R": 600.0, "G": 540.0, "B": 460.0}

#: Step in size parameter of the polydisperse Mie average, and the largest size parameter.
_MIE_X_STEP = 0.15
_MIE_X_MAX = 3000.0


def _parse_m(value: Any) -> complex:
    try:
        m = complex(value)
    except (TypeError, ValueError):
        raise ValueError(f"m_rel = {value!r} is not a (complex) number") from None
    if not (math.isfinite(m.real) and math.isfinite(m.imag)) or m.real <= 0:
        raise ValueError(f"m_rel = {value!r} must be finite with a positive real part")
    # miepython's convention is m = n − ik with k ≥ 0 for absorption
    return complex(m.real, -abs(m.imag))


class MiePhase(_ModelMethods, _Frozen):
    """Mie phase function of spheres in a medium (miepython), optionally a log-normal polydispersion.

    ``m_rel``: particle index / medium index (complex allowed, absorption as ±ik);
    ``wavelength_nm``: vacuum wavelength; ``diameter_um``: sphere diameter (the median of the
    number distribution when ``sigma_ln`` is given); ``n_medium``: index of the liquid (sets the
    wavelength inside it: size parameter x = π d n_medium / λ); ``sigma_ln``: standard deviation of
    ln d of a log-normal number distribution (None or 0: monodisperse); ``n_sizes``: the least
    number of sizes in the size average (more are used when the distribution is wide, see below);
    ``x_step``: the size-parameter step of that average.

    Amplitudes: S1, S2 from miepython's Mie coefficients (``an_bn``), summed over orders with the
    angular functions π_n, τ_n on Gauss–Legendre nodes in μ; the unpolarised intensity
    (|S1|² + |S2|²)/2 is ∝ C_sca·p_d, so the polydisperse phase function is the number-weighted
    sum of intensities, normalised at the end.  The size average is a trapezoid rule on a uniform
    grid in x (step ≤ 0.15, ±6σ, trimmed where the scattering weight is < 1e-12): p_d(θ) ripples in
    x with periods ≳ 1.4, which a Gauss–Hermite rule in ln d does not resolve.  Accuracy of the
    default step against a 7× finer one: 3e-8 for d = 1 µm, σ = 0.3; for d ≳ 5 µm narrow
    resonances make the backward hemisphere converge slowly (~1 % at 150°, 0.4 % below 90°).  The mixture is a
    polynomial in μ (degree 2N for N Mie terms), stored as its exact Legendre expansion
    p(μ) = Σ (2l+1)/(4π) χ_l P_l(μ): evaluation is fast (Clenshaw), normalisation exact (χ_0 = 1)
    and g = χ_1.
    """

    name = "mie"

    def __init__(
        self,
        m_rel: complex | float,
        wavelength_nm: float,
        diameter_um: float,
        *,
        n_medium: float = 1.33,
        sigma_ln: float | None = None,
        n_sizes: int = 32,
        x_step: float = _MIE_X_STEP,
    ) -> None:
        self.m_rel = _parse_m(m_rel)
        self.wavelength_nm = finite_number("wavelength_nm", wavelength_nm)
        self.diameter_um = finite_number("diameter_um", diameter_um)
        self.n_medium = finite_number("n_medium", n_medium)
        for nm, val in (("wavelength_nm", self.wavelength_nm), ("diameter_um", self.diameter_um),
                        ("n_medium", self.n_medium)):
            if val <= 0:
                raise ValueError(f"{nm} = {val!r} must be > 0")
        sig = None if sigma_ln is None else finite_number("sigma_ln", sigma_ln)
        if sig is not None and sig < 0:
            raise ValueError(f"sigma_ln = {sigma_ln!r} must be ≥ 0")
        self.sigma_ln = sig if sig else None
        self.n_sizes = _check_n(n_sizes, "n_sizes", 1)
        self.x_step = finite_number("x_step", x_step)
        if not 0 < self.x_step <= 1.0:
            raise ValueError(f"x_step = {x_step!r} must lie in (0, 1] (size-parameter step of the size average)")
        self._coef, self._g, self.size_parameter = self._expand()
        self._cdf_coef = _leg.legint(self._coef, lbnd=-1.0) * TWO_PI
        self._coef.setflags(write=False)
        self._cdf_coef.setflags(write=False)
        self._freeze()

    def _expand(self) -> tuple[FloatArray, float, float]:
        import miepython

        x0 = math.pi * self.diameter_um * 1e3 * self.n_medium / self.wavelength_nm
        if self.sigma_ln is None:
            xs, wq = np.array([x0]), np.array([1.0])
        else:
            sig = self.sigma_ln
            # scattering weight of ln x ∝ Gaussian · x² (geometric cross-section; Q_sca ≤ ~4)
            probe = np.linspace(-6.0, 6.0, 2401)
            keep = np.flatnonzero(-0.5 * probe**2 + 2.0 * sig * probe >= math.log(1e-12) + np.max(
                -0.5 * probe**2 + 2.0 * sig * probe))
            lo, hi = x0 * math.exp(sig * probe[keep[0]]), x0 * math.exp(sig * probe[keep[-1]])
            n = max(self.n_sizes, int(math.ceil((hi - lo) / self.x_step)) + 1)
            xs = np.linspace(lo, hi, n)
            wq = np.exp(-0.5 * (np.log(xs / x0) / sig) ** 2) / xs  # log-normal number density in x
            wq[[0, -1]] *= 0.5
        if xs.max() > _MIE_X_MAX:
            raise ValueError(
                f"size parameter {xs.max():.0f} (diameter_um = {self.diameter_um!r}) exceeds {_MIE_X_MAX}: "
                "too many Mie terms for the Legendre expansion; tabulate the phase function instead"
            )
        coeffs = [miepython.an_bn(self.m_rel, float(x)) for x in xs]
        n_max = max(len(a) for a, _ in coeffs)
        lmax = 2 * n_max
        from scipy.special import roots_legendre  # O(n) nodes; numpy's leggauss is O(n³)

        mu, w = roots_legendre(lmax + 8)  # exact for the moments: integrand degree ≤ 4 n_max
        order = np.arange(1, n_max + 1, dtype=np.float64)
        pi_n, tau_n = _mie_angular(mu, n_max)
        cn = (2.0 * order + 1.0) / (order * (order + 1.0))
        mix = np.zeros(mu.size)
        for start in range(0, xs.size, 256):  # bounded memory for wide distributions
            block = coeffs[start : start + 256]
            A = np.zeros((len(block), n_max), dtype=np.complex128)
            B = np.zeros_like(A)
            for i, (a, b) in enumerate(block):
                A[i, : len(a)] = a
                B[i, : len(b)] = b
            A *= cn
            B *= cn
            s1 = A @ pi_n + B @ tau_n
            s2 = A @ tau_n + B @ pi_n
            inten = 0.5 * (np.abs(s1) ** 2 + np.abs(s2) ** 2)  # ∝ C_sca · p_d(μ)
            mix += wq[start : start + 256] @ inten
        chi = TWO_PI * (w * mix) @ _leg.legvander(mu, lmax)
        chi = chi / chi[0]
        coef = (2.0 * np.arange(lmax + 1) + 1.0) / FOUR_PI * chi
        # drop the numerically-zero tail beyond the polynomial degree
        nz = np.flatnonzero(np.abs(chi) > 1e-15)
        coef = coef[: int(nz[-1]) + 1]
        return np.ascontiguousarray(coef), float(chi[1]), float(x0)

    def _pdf_mu(self, mu: FloatArray) -> FloatArray:
        return np.maximum(_leg.legval(mu, self._coef), 0.0)

    def pdf(self, theta: ArrayLike) -> FloatArray:
        x, y = _angles_xy(theta)
        return self._pdf_mu(np.where(x < y, 1.0 - x, y - 1.0))

    def pdf_mu(self, mu: ArrayLike) -> FloatArray:
        x, _ = _mu_xy(mu)
        return self._pdf_mu(1.0 - x)

    def mean_cosine(self) -> float:
        return self._g

    def legendre_moments(self) -> FloatArray:
        """χ_l = ∫ p P_l(μ) dω (χ_0 = 1, χ_1 = g)."""
        return np.asarray(self._coef * FOUR_PI / (2.0 * np.arange(self._coef.size) + 1.0))

    def cap_mass(self, x: ArrayLike) -> FloatArray:
        xa = np.clip(np.asarray(x, dtype=np.float64), 0.0, 2.0)
        return np.asarray(np.clip(1.0 - _leg.legval(1.0 - xa, self._cdf_coef), 0.0, 1.0))

    def theta_grid(self, n: int = DEFAULT_GRID_N) -> FloatArray:
        """θ grid (rad) refined at the diffraction peak of the largest relevant size."""
        # diffraction lobe of the largest relevant size: width ~1/x in θ, 1/(2x²) in x
        xmax = self.size_parameter * (math.exp(2.0 * self.sigma_ln) if self.sigma_ln else 1.0)
        c = min(0.5 / xmax**2, _peak_width_c(max(min(self.mean_cosine(), 0.9999), 1e-3)))
        # the g whose HG peak width is c: (1−g)²/(2g) = c
        g_eq = 1.0 + c - math.sqrt(c * c + 2.0 * c)
        return phase_grid(min(max(g_eq, 0.0), 0.9999), n)

    def spec(self) -> str:
        m = self.m_rel
        mtxt = _fmt(m.real) if m.imag == 0 else f"{_fmt(m.real)}{_fmt(m.imag)}j"
        parts = [f"d={_fmt(self.diameter_um)}um", f"m={mtxt}", f"wl={_fmt(self.wavelength_nm)}nm",
                 f"nmed={_fmt(self.n_medium)}"]
        if self.sigma_ln is not None:
            parts.append(f"sigma={_fmt(self.sigma_ln)}")
            if self.n_sizes != 32:
                parts.append(f"nsizes={self.n_sizes}")
            if self.x_step != _MIE_X_STEP:
                parts.append(f"xstep={_fmt(self.x_step)}")
        return "mie:" + ",".join(parts)

    def with_wavelength(self, wavelength_nm: float) -> MiePhase:
        return MiePhase(self.m_rel, wavelength_nm, self.diameter_um, n_medium=self.n_medium,
                        sigma_ln=self.sigma_ln, n_sizes=self.n_sizes, x_step=self.x_step)

    def for_channel(self, channel: str, wavelengths_nm: Mapping[str, float] = CHANNEL_WAVELENGTHS_NM) -> MiePhase:
        """The same particles seen at the representative wavelength of ``channel`` (R/G/B)."""
        if channel not in wavelengths_nm:
            raise ValueError(f"channel = {channel!r} is not one of {sorted(wavelengths_nm)}")
        return self.with_wavelength(wavelengths_nm[channel])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MiePhase):
            return NotImplemented
        return self.spec() == other.spec()

    def __hash__(self) -> int:
        return hash(self.spec())

    def __repr__(self) -> str:
        return f"MiePhase({self.spec()!r}, x={self.size_parameter:.4g}, g={self._g:.6g})"


def _mie_angular(mu: FloatArray, n_max: int) -> tuple[FloatArray, FloatArray]:
    """π_n(μ) = P_n^1/sinθ and τ_n(μ) = dP_n^1/dθ for n = 1 … n_max (rows), by recurrence."""
    pi_n = np.zeros((n_max, mu.size))
    tau_n = np.zeros((n_max, mu.size))
    prev, cur = np.zeros_like(mu), np.ones_like(mu)
    for n in range(1, n_max + 1):
        pi_n[n - 1] = cur
        tau_n[n - 1] = n * mu * cur - (n + 1) * prev
        prev, cur = cur, ((2 * n + 1) * mu * cur - (n + 1) * prev) / n
    return pi_n, tau_n


def mie_rgb(
    m_rel: complex | float,
    diameter_um: float,
    *,
    wavelengths_nm: Mapping[str, float] = CHANNEL_WAVELENGTHS_NM,
    n_medium: float = 1.33,
    sigma_ln: float | None = None,
    n_sizes: int = 32,
    x_step: float = _MIE_X_STEP,
) -> dict[str, MiePhase]:
    """One Mie model per channel (default R/G/B at 600/540/460 nm; m_rel taken as dispersion-free)."""
    return {
        ch: MiePhase(m_rel, wl, diameter_um, n_medium=n_medium, sigma_ln=sigma_ln, n_sizes=n_sizes, x_step=x_step)
        for ch, wl in wavelengths_nm.items()
    }
