"""Input checks shared by the science modules: errors name the field, the value and its unit."""

from __future__ import annotations

import math
from typing import Any


def finite_number(name: str, value: Any, unit: str = "") -> float:
    """``float(value)``, refusing non-numbers, NaN and ±Inf with a message naming ``name`` (and
    ``unit``, when the quantity has one)."""
    in_unit = f" ({unit})" if unit else ""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} is not a number{in_unit}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} = {value!r} must be finite{in_unit}")
    return v
