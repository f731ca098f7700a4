"""The estimators' single-scattering kernel: the one K-matrix builder of the forward model.

:func:`annulus_kernel` (bin-averaged E1 = K @ p(θ_nodes), mm⁻² per unit beam power and unit σs
by default) and :func:`pencil_rE1_matrix` (r·E1 at single radii) are those of
:mod:`phasecat.pipelines.forward.kernel`, whose defaults (the ``"fixed"`` quadrature, p held at
p(θ_0) below the first node) are the estimators' choices.
"""

from __future__ import annotations

from ..forward.kernel import annulus_kernel, pencil_rE1_matrix

__all__ = ["annulus_kernel", "pencil_rE1_matrix"]
