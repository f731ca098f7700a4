"""Small linear-algebra helpers shared by the estimate and the multiple-scattering fit."""

from __future__ import annotations

import numpy as np


def interp_matrix(x_from: np.ndarray, x_to: np.ndarray) -> np.ndarray:
    """Matrix of linear interpolation between two grids.

    Parameters
    ----------
    x_from : numpy.ndarray
        Ascending grid the values are given on (any unit, e.g. rad), at least two points.
    x_to : numpy.ndarray
        Points to interpolate at, in the unit of ``x_from`` and within its range.

    Returns
    -------
    numpy.ndarray
        M of shape (``x_to.size``, ``x_from.size``) with f(x_to) = M @ f(x_from).
    """
    M = np.zeros((x_to.size, x_from.size))
    j = np.clip(np.searchsorted(x_from, x_to) - 1, 0, x_from.size - 2)
    f = np.clip((x_to - x_from[j]) / (x_from[j + 1] - x_from[j]), 0.0, 1.0)
    M[np.arange(x_to.size), j] = 1.0 - f
    M[np.arange(x_to.size), j + 1] = f
    return M
