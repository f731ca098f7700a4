"""How long a preview's light paths must be: the path depth from an energy budget.

Cutting a path after ``max_depth`` interactions drops the light it would still have carried, so an
image of a dense liquid darkens when paths are too short; paths longer than needed cost render time.
The light a path can still carry after k scatterings in the liquid is bounded by what is left inside
the liquid after k scatterings: each scattering keeps the albedo α = σs/σt of it, and a walk that
has left the liquid carries nothing more into it.  :func:`depth_budget` follows such walks — a
random walk with exponential free paths of mean 1/σt and Henyey–Greenstein turns of the channel's
mean cosine g (the path-length statistics of a walk depend on the phase function through g, the
similarity relation) — through a ball of the scene's radius, starting inward at its surface, and takes
the smallest k at which the energy still inside is at most ``tolerance`` of the energy that has
left.  That bound is what the image can lose, whatever the concentration; it replaces a cap on the
concentration, which shows a different liquid.

It is the absorption (α < 1) and the escape together that make the budget finite: a clear, dilute
medium needs a few scatterings, milk at its own concentration a few hundred, and a lossless dense
medium (α = 1) as many as its walks take to diffuse out — capped at ``max_depth``, with the bound
the cap leaves reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from phasecat.pipelines._validation import finite_number

#: interactions a preview path spends on surfaces (glass and liquid boundaries in and out, floor)
SURFACE_EVENTS = 8
#: walks simulated per channel (the bound's own Monte Carlo noise is ~1/√N of it)
WALKS = 4096


@dataclass(frozen=True)
class DepthBudget:
    """The path depth a preview needs and what it leaves out."""

    max_depth: int  #: path length to render with (scatterings needed + :data:`SURFACE_EVENTS`), ≤ the cap
    scatterings: dict[str, int]  #: per channel, the scatterings its walks need
    truncated: dict[str, float]  #: per channel, bound on the light lost at ``max_depth`` (fraction of what left)
    capped: bool  #: the cap, not the tolerance, set ``max_depth``


def _hg_cosines(g: float, u: np.ndarray) -> np.ndarray:
    """cos θ of Henyey–Greenstein samples for uniforms ``u``."""
    if abs(g) < 1e-6:
        return 1.0 - 2.0 * u
    s = (1.0 - g * g) / (1.0 - g + 2.0 * g * u)
    return np.clip((1.0 + g * g - s * s) / (2.0 * g), -1.0, 1.0)


def _turn(d: np.ndarray, mu: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Unit directions ``d`` (N×3) turned by polar cosine ``mu`` and azimuth ``phi``."""
    helper = np.where(np.abs(d[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    a = np.cross(d, helper)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(d, a)
    st = np.sqrt(np.maximum(0.0, 1.0 - mu * mu))[:, None]
    out = mu[:, None] * d + st * (np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def _inside_energy(sigma_t: float, albedo: float, g: float, radius: float, k_max: int, seed: int) -> np.ndarray:
    """E[k]: energy still inside the ball after k scatterings (k = 0 … k_max), per unit energy entering."""
    rng = np.random.default_rng(seed)
    n = WALKS
    # enter at the north pole, cosine-weighted inward (diffuse light through the surface)
    pos = np.tile(np.array([[0.0, 0.0, radius]]), (n, 1))
    u1, u2 = rng.random(n), rng.random(n)
    ct, phi = np.sqrt(u1), 2.0 * math.pi * u2
    st = np.sqrt(1.0 - ct * ct)
    d = np.stack([st * np.cos(phi), st * np.sin(phi), -ct], axis=1)
    inside = np.zeros(k_max + 1)
    alive = np.arange(n)
    for k in range(k_max + 1):
        # fly to the next event; a walk whose flight leaves the ball has escaped
        t = rng.exponential(1.0 / sigma_t, alive.size)
        pos_new = pos[alive] + t[:, None] * d[alive]
        stay = np.einsum("ij,ij->i", pos_new, pos_new) < radius * radius
        alive, pos_new = alive[stay], pos_new[stay]
        inside[k] = alive.size / n * albedo**k
        if alive.size == 0:
            break
        pos[alive] = pos_new
        d[alive] = _turn(d[alive], _hg_cosines(g, rng.random(alive.size)), 2.0 * math.pi * rng.random(alive.size))
    return inside


def depth_budget(
    channels: dict[str, tuple[float, float, float]],
    *,
    radius_mm: float,
    tolerance: float = 0.01,
    max_depth: int = 1024,
    seed: int = 0,
) -> DepthBudget:
    """The path depth that loses at most ``tolerance`` of the light of each channel.

    ``channels``: name → (σt, σs in mm⁻¹, g) as rendered (after concentration and delta-M).
    ``radius_mm``: half the smallest extent of the liquid.  ``max_depth``: the most the budget may ask
    for (rendering cost grows with it).  Deterministic for a given ``seed``.
    """
    radius = finite_number("radius_mm", radius_mm, "mm")
    tol = finite_number("tolerance", tolerance, "fraction")
    if radius <= 0:
        raise ValueError(f"radius_mm = {radius_mm!r} must be positive")
    if not 0 < tol < 1:
        raise ValueError(f"tolerance = {tolerance!r} must lie in (0, 1)")
    if isinstance(max_depth, bool) or not isinstance(max_depth, int) or max_depth <= SURFACE_EVENTS:
        raise ValueError(f"max_depth = {max_depth!r} must be an integer > {SURFACE_EVENTS}")
    k_cap = max_depth - SURFACE_EVENTS
    need: dict[str, int] = {}
    lost: dict[str, float] = {}
    for name, (sigma_t, sigma_s, g) in channels.items():
        if not (math.isfinite(sigma_t) and math.isfinite(sigma_s) and math.isfinite(g)) or sigma_t < 0 or sigma_s < 0:
            raise ValueError(f"channel {name}: sigma_t = {sigma_t!r}, sigma_s = {sigma_s!r}, g = {g!r} must be finite, ≥ 0")
        if sigma_s <= 0 or sigma_t <= 0:
            need[name], lost[name] = 0, 0.0  # no scattering: one straight flight
            continue
        e = _inside_energy(sigma_t, min(sigma_s / sigma_t, 1.0), float(np.clip(g, -0.999, 0.999)), radius, k_cap, seed)
        # energy that has left by step k: what entered, less what is inside and what was absorbed
        absorbed = np.concatenate([[0.0], np.cumsum(e[:-1] * (1.0 - min(sigma_s / sigma_t, 1.0)))])
        left = np.maximum(1.0 - e - absorbed, 1e-12)
        ratio = e / left
        ok = np.flatnonzero(ratio <= tol)
        k = int(ok[0]) if ok.size else k_cap
        need[name], lost[name] = k, float(ratio[k])
    depth = min(max_depth, max(need.values(), default=0) + SURFACE_EVENTS)
    return DepthBudget(max_depth=depth, scatterings=need, truncated=lost,
                       capped=any(v > tol for v in lost.values()))
