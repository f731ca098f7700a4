"""The concentration of the liquid a preview shows, from the measurement's dilution.

A phase function is measured on a diluted sample; the preview shows the liquid itself: ``concentration``
(the dilution factor, or read from the measurement conditions) multiplies σt and σs (coefficients are
linear in the number of particles; the phase function does not change).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any

from phasecat.pipelines._validation import finite_number

#: keys of a measurement's conditions that give the dilution factor D (sample volume / liquid volume ≥ 1)
DILUTION_KEYS: tuple[str, ...] = ("dilution", "dilution_factor")
#: keys that give the liquid's volume fraction in the measured sample (0 < c ≤ 1, D = 1 / c)
FRACTION_KEYS: tuple[str, ...] = ("volume_fraction", "concentration")


def parse_dilution(value: Any, *, name: str = "dilution") -> float:
    """A dilution factor D ≥ 1 from a number (400), a ratio string ``"1:400"`` or a fraction ``"1/400"``.

    ``"1:400"`` is read as the laboratory's dilution ratio, one part of liquid in 400 parts of sample
    (D = 400), not one part in 401.  D multiplies the measured σt, σs to give the liquid's own.
    """
    if isinstance(value, bool):
        raise ValueError(f"{name} = {value!r} is not a dilution factor")
    if isinstance(value, str):
        text = value.strip().replace(" ", "")
        m = re.fullmatch(r"([0-9.eE+-]+)[:/]([0-9.eE+-]+)", text)
        try:
            d = float(m.group(2)) / float(m.group(1)) if m else float(text)
        except (ValueError, ZeroDivisionError):
            raise ValueError(f"{name} = {value!r} is neither a number nor a ratio such as '1:400'") from None
    else:
        d = finite_number(name, value, "dilution factor")
    if not math.isfinite(d) or d < 1.0:
        raise ValueError(f"{name} = {value!r} must be a dilution factor ≥ 1 (1: undiluted, 400: one part in 400)")
    return d


def concentration_from_conditions(conditions: Any) -> float | None:
    """How much stronger the liquid is than its measured sample, from the measurement conditions.

    ``conditions``: a mapping or an object with ``dilution`` / ``dilution_factor`` (see
    :func:`parse_dilution`) or ``volume_fraction`` / ``concentration`` (the liquid's volume fraction in
    the sample, 0 < c ≤ 1).  Returns the factor D ≥ 1 that turns the measured σt, σs into the liquid's,
    or None when the conditions say nothing about dilution.  Coefficients scale linearly with the number
    of particles: D assumes single-particle optics do not change with concentration (no dependent scattering).
    """
    if conditions is None:
        return None

    def get(key: str) -> Any:
        if isinstance(conditions, Mapping):
            return conditions.get(key)
        return getattr(conditions, key, None)

    for key in DILUTION_KEYS:
        v = get(key)
        if v is not None:
            return parse_dilution(v, name=f"conditions.{key}")
    for key in FRACTION_KEYS:
        v = get(key)
        if v is None:
            continue
        try:
            c = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"conditions.{key} = {v!r} is not a number") from None
        if not (math.isfinite(c) and 0.0 < c <= 1.0):
            raise ValueError(f"conditions.{key} = {v!r} must be a volume fraction in (0, 1]")
        return 1.0 / c
    return None
