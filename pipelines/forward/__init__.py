"""The single-scattering forward model of the screen irradiance and its one K matrix.

:mod:`.single` holds the pointwise model E1(r) (pencil or uniform disc beam, exact slant
attenuation) and its references; :mod:`.kernel` the matrix K with annulus-mean E1 = K @ p(θ_nodes)
that the forward model and the estimators share.  Units: mm, mm⁻¹, radians, p in sr⁻¹ with
∫ p dω = 1.
"""

from __future__ import annotations

from .kernel import annulus_kernel, hat_basis, pencil_rE1_matrix, single_scattering_kernel
from .single import (
    paper_eq6_flux,
    single_scattering_irradiance,
    single_scattering_irradiance_depth_integral,
    unscattered_power,
)

__all__ = [
    "annulus_kernel",
    "hat_basis",
    "paper_eq6_flux",
    "pencil_rE1_matrix",
    "single_scattering_irradiance",
    "single_scattering_irradiance_depth_integral",
    "single_scattering_kernel",
    "unscattered_power",
]
