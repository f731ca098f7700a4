"""Input checks shared by the science modules: errors name the field, the value and its unit."""

from __future__ import annotations

import math
from typing import Any


def finite_number(name: str, value: Any, unit: str) -> float:
    """``float(value)``, refusing non-numbers, NaN and ±Inf with a message naming ``name``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} is not a number ({unit})") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} = {value!r} must be finite ({unit})")
    return v
