"""Shared helpers of the photon-tracer tests."""

from __future__ import annotations

import math

import numpy as np

from tests.conftest import require


def require_opencl() -> None:
    """Skip locally / fail in CI when no OpenCL device can be opened."""
    try:
        from phasecat.pipelines.photon.opencl import get_runtime

        get_runtime()
        ok, why = True, ""
    except Exception as exc:  # no ICD, no platform, broken driver
        ok, why = False, f"no usable OpenCL device: {exc}"
    require(ok, why)


def pull(a: float, sa: float, b: float, sb: float = 0.0) -> float:
    """(a − b) in units of the combined standard error."""
    s = math.hypot(sa, sb)
    return (a - b) / s if s > 0 else (0.0 if a == b else math.inf)


def energy_balance(bt, specular: float) -> tuple[float, float]:
    """Total energy per photon (specular + Rd + Tu + Td + absorbed + walls) and its batch stderr."""
    from phasecat.pipelines.photon.tally import batch_mean_stderr

    per_batch = bt.scalars.sum(axis=1) + specular * bt.photons
    m, s = batch_mean_stderr(per_batch, bt.photons)
    return float(m), float(s)


def chi2(a: np.ndarray, sa: np.ndarray, b: np.ndarray, sb: np.ndarray | None = None) -> tuple[float, int]:
    """χ² of a − b over bins with a nonzero combined error, and the number of such bins."""
    var = sa**2 + (0.0 if sb is None else sb**2)
    use = var > 0
    return float(np.sum((a[use] - b[use]) ** 2 / var[use])), int(use.sum())
