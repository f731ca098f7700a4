"""What the catalogue accepts as a table, beyond the schema's own checks.

The schema checks each field (finite, θ increasing in [0, π], p ≥ 0) and the
normalisation of a table that spans the whole sphere.  Here, on the unit-sphere
form of the table:

* its length is bounded (:data:`MAX_TABLE_POINTS`), which bounds every derived view;
* a whole-sphere table's declared ``g`` must be its own mean cosine (trapezoid rule in
  μ = cosθ, as the extraction computes it) within :data:`G_TOLERANCE`;
* a partial-range table cannot hold more than the whole sphere does: its integral over
  the range it covers is at most 1 (within the schema's normalisation tolerance), and no
  value exceeds :data:`MAX_VALUE`.
"""

from __future__ import annotations

import math

from phasecat.schemas import PhaseFunctionTable, sphere_integral
from phasecat.schemas.phase import NORMALIZATION_RTOL

from .errors import InconsistentTable, LimitExceeded

#: samples per table at most (an extraction writes a few hundred to a few thousand)
MAX_TABLE_POINTS = 65_536
#: |declared g − the table's own mean cosine| allowed for a whole-sphere table
G_TOLERANCE = 0.01
#: the largest p (sr⁻¹) accepted: an HG peak of g = 0.99999 is 1.6·10⁹ sr⁻¹
MAX_VALUE = 1e10


def covers_sphere(theta: list[float]) -> bool:
    return theta[0] <= 1e-9 and theta[-1] >= math.pi - 1e-9


def check_table(table: PhaseFunctionTable) -> None:
    """Raise :class:`LimitExceeded` or :class:`InconsistentTable` for a table the catalogue refuses."""
    # lazy: NumPy (~0.15 s to import) only when a table is published, not for the catalogue's reads
    import numpy as np

    ch = table.channel.value
    n = len(table.theta)
    if n > MAX_TABLE_POINTS:
        raise LimitExceeded(f"channel {ch}: a table of {n} samples exceeds the limit of {MAX_TABLE_POINTS}")
    t = table.to_unit_sphere()
    theta = np.asarray(t.theta, dtype=np.float64)
    p = np.asarray(t.values, dtype=np.float64)
    peak = float(p.max())
    if peak > MAX_VALUE:
        raise InconsistentTable(
            f"channel {ch}: values[{int(p.argmax())}] = {peak:.6g} sr⁻¹ exceeds {MAX_VALUE:.0e}, "
            "more than any phase function normalised to ∫p dω = 1 reaches"
        )
    total = sphere_integral(theta, p)
    if covers_sphere(t.theta):
        g = sphere_integral(theta, p * np.cos(theta)) / total
        if abs(g - t.g) > G_TOLERANCE:
            raise InconsistentTable(
                f"channel {ch}: declared g = {t.g:.6g} but the table's own mean cosine is {g:.6g} "
                f"(allowed difference {G_TOLERANCE})"
            )
    elif total > 1.0 + NORMALIZATION_RTOL:
        raise InconsistentTable(
            f"channel {ch}: the values integrate to {total:.6g} over θ ∈ [{t.theta[0]:.4g}, {t.theta[-1]:.4g}] rad, "
            "more than the whole sphere holds (1 for ∫p dω = 1)"
        )
