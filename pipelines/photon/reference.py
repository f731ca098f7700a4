"""NumPy reference tracer: the same physics as the OpenCL kernel, in float64, slow and simple.

It exists to check the kernel statistically (tests/unit/test_photon_reference.py) and as the baseline of
the benchmark.  Photons are traced in vectorised chunks; its random numbers come from NumPy's
Philox bit generator, so it agrees with the kernel in distribution, not photon by photon.
MCML conventions: weights with implicit capture (absorb σa/σt of the weight at each interaction),
Russian roulette below 1e-4 with survival chance 0.1, all-or-none Fresnel reflection at the
surfaces, the |uz| ≈ 1 rotation special case, renormalised directions.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .scene import Beam, Medium, SlabScene, phase_kind, phase_table_one_minus_mu
from .tally import DEFAULT_MAX_EVENTS, NBATCH, BatchTallies

__all__ = ["run_reference", "sample_one_minus_mu"]

WEIGHT_THRESHOLD = 1e-4
ROULETTE_CHANCE = 0.1


def _hg_one_minus_mu(ga: np.ndarray, xi: np.ndarray) -> np.ndarray:
    den = 1.0 - ga + 2.0 * ga * xi
    t = (1.0 - ga * ga) / den
    return (1.0 - ga) * (1.0 - xi) * (t + 1.0 - ga) / den


def sample_one_minus_mu(medium: Medium, u: np.ndarray, table: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(1 − μ, μ) of scattering-angle samples for uniforms ``u`` (the kernel's sampling rules)."""
    kind = phase_kind(medium.phase)
    if kind == 2:
        assert table is not None
        pos = u * (table.size - 1)
        i = np.minimum(pos.astype(np.int64), table.size - 2)
        fr = pos - i
        om = np.clip(table[i] * (1.0 - fr) + table[i + 1] * fr, 0.0, 2.0)
        return om, 1.0 - om
    if kind == 1:
        w, g1, g2 = float(medium.phase.weight), float(medium.phase.g1), float(medium.phase.g2)
        if w >= 1.0:
            g, xi = np.full_like(u, g1), u
        elif w <= 0.0:
            g, xi = np.full_like(u, g2), u
        else:
            first = u < w
            g = np.where(first, g1, g2)
            xi = np.clip(np.where(first, u / w, (u - w) / (1.0 - w)), 0.0, 1.0)
    else:
        g, xi = np.full_like(u, float(medium.phase.g)), u
    om = np.clip(_hg_one_minus_mu(np.abs(g), xi), 0.0, 2.0)
    mu = np.where(g < 0, om - 1.0, 1.0 - om)
    return np.where(g < 0, 2.0 - om, om), mu


def _fresnel(n1: float, n2: np.ndarray, ca1: np.ndarray) -> np.ndarray:
    """MCML's RFresnel (unpolarised), vectorised."""
    sa1 = np.sqrt(np.maximum(0.0, 1.0 - ca1 * ca1))
    sa2 = n1 * sa1 / n2
    tir = sa2 >= 1.0
    ca2 = np.sqrt(np.maximum(0.0, 1.0 - np.minimum(sa2, 1.0) ** 2))
    cap = ca1 * ca2 - sa1 * sa2
    cam = ca1 * ca2 + sa1 * sa2
    sap = sa1 * ca2 + ca1 * sa2
    sam = sa1 * ca2 - ca1 * sa2
    with np.errstate(divide="ignore", invalid="ignore"):
        r = 0.5 * sam * sam * (cam * cam + cap * cap) / np.maximum(sap * sap * cam * cam, 1e-300)
    rn = ((n2 - n1) / (n2 + n1)) ** 2
    r = np.where(ca1 > 1.0 - 1e-12, rn, r)
    r = np.where((ca1 < 1e-12) | tir, 1.0, r)
    r = np.where(n2 == n1, 0.0, r)
    return np.clip(r, 0.0, 1.0)


def _entry_points(beam: Beam, rng: np.random.Generator, m: int) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) in mm where ``m`` photons enter the medium: on the axis (pencil beam) or drawn from the
    beam's profile (top hat or Gaussian of radius ``beam.radius_mm``)."""
    if beam.profile == "pencil":
        x = np.zeros(m)
        y = np.zeros(m)
        return x, y
    ub, phb = rng.random(m), 2 * math.pi * rng.random(m)
    rb = beam.radius_mm * (np.sqrt(ub) if beam.profile == "tophat" else np.sqrt(-0.5 * np.log1p(-ub)))
    return rb * np.cos(phb), rb * np.sin(phb)


def _wall_distance(tank: int, ta: float, tb: float, xs: np.ndarray, ys: np.ndarray, uxs: np.ndarray,
                   uys: np.ndarray) -> np.ndarray:
    """Path length (mm, ≥ 0) to the tank's side wall: cylinder of radius ``ta`` (code 1), box of half
    widths ``ta``, ``tb`` (code 2), none (slab: ∞).  Call under ``np.errstate``: a direction along an
    axis divides by zero."""
    if tank == 1:
        a2 = uxs * uxs + uys * uys
        bq = xs * uxs + ys * uys
        cq = xs * xs + ys * ys - ta * ta
        dw = np.where(a2 > 1e-300, (-bq + np.sqrt(np.maximum(bq * bq - a2 * cq, 0.0))) / a2, np.inf)
        return np.maximum(dw, 0.0)
    if tank == 2:
        dxw = np.where(np.abs(uxs) > 1e-300, (np.where(uxs > 0, ta, -ta) - xs) / uxs, np.inf)
        dyw = np.where(np.abs(uys) > 1e-300, (np.where(uys > 0, tb, -tb) - ys) / uys, np.inf)
        return np.maximum(np.minimum(dxw, dyw), 0.0)
    return np.full(xs.size, np.inf)


def _scattered_direction(uxs: np.ndarray, uys: np.ndarray, uzs: np.ndarray, om: np.ndarray, ct: np.ndarray,
                         u3: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit directions after scattering by 1 − μ = ``om`` (μ = ``ct``) at azimuth 2π·``u3`` (MCML's
    rotation, with its special case for a direction along ±z), renormalised."""
    stt = np.sqrt(np.maximum(om * (2.0 - om), 0.0))
    phi = 2.0 * math.pi * u3
    cp, sp = np.cos(phi), np.sin(phi)
    tmp = np.sqrt(uxs * uxs + uys * uys)
    along = tmp < 1e-10
    with np.errstate(divide="ignore", invalid="ignore"):
        itmp = 1.0 / np.maximum(tmp, 1e-300)
        nux = stt * (uxs * uzs * cp - uys * sp) * itmp + uxs * ct
        nuy = stt * (uys * uzs * cp + uxs * sp) * itmp + uys * ct
    nuz = -stt * cp * tmp + uzs * ct
    nux = np.where(along, stt * cp, nux)
    nuy = np.where(along, stt * sp, nuy)
    nuz = np.where(along, np.where(uzs >= 0, ct, -ct), nuz)
    nrm = 1.0 / np.sqrt(nux * nux + nuy * nuy + nuz * nuz)
    return nux * nrm, nuy * nrm, nuz * nrm


def _tally_screen(out: BatchTallies, b: np.ndarray, ns: np.ndarray, xs: np.ndarray, ys: np.ndarray,
                  uzs: np.ndarray, ws: np.ndarray, bot: np.ndarray, *, r_max: float, bins: int,
                  screen_w: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Add the photons leaving through the bottom (``bot``) within ``r_max`` mm of the axis to the radial
    tally, by batch ``b`` and scattering order ``ns``; (mask, bin, weight) of them, None when none does."""
    r = np.hypot(xs, ys)
    binned = bot & (r < r_max)
    if not binned.any():
        return None
    ib = np.minimum((r[binned] * (bins / r_max)).astype(np.int64), bins - 1)
    wb = ws[binned]
    if screen_w is not None:
        # the kernel's rule: T at the incidence cosine |uz|, linear in the table uniform in
        # cos from 0 to 1; only the radial tally (what the camera sees) carries it
        cu = np.minimum(np.abs(uzs[binned]), 1.0) * (screen_w.size - 1)
        ci = np.minimum(cu.astype(np.int64), screen_w.size - 2)
        cf = cu - ci
        wb = wb * (screen_w[ci] * (1.0 - cf) + screen_w[ci + 1] * cf)
    np.add.at(out.radial, (b[binned], np.minimum(ns[binned], 2), ib), wb)
    return binned, ib, wb


def _forced_free_path(low: np.ndarray, zs: np.ndarray, uzs: np.ndarray, u0r: np.ndarray, sl: np.ndarray,
                      ws: np.ndarray, *, L: float, st: float) -> tuple[np.ndarray, np.ndarray]:
    """(optical free path, weight) with the photons of order ≤ 1 (``low``) that move down forced to scatter
    before the bottom: free paths are memoryless, so such a photon redraws its path from the exponential
    truncated at the optical depth τ to the bottom (uniforms ``u0r`` in [0, 1)), its weight × 1 − e^(−τ)."""
    forced = low & (uzs > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = st * np.where(forced, (L - zs) / np.where(forced, uzs, 1.0), 0.0)
    chance = -np.expm1(-tau)
    return np.where(forced, -np.log1p(-u0r * chance), sl), np.where(forced, ws * chance, ws)


def run_reference(scene: SlabScene, medium: Medium, *, photons: int, seed: int, first_index: int = 0,
                  chunk: int = 65536, table_n: int = 16385, record: Any = None,
                  max_events: int = DEFAULT_MAX_EVENTS, force_order2: bool = False) -> BatchTallies:
    """Trace ``photons`` photons (indices ``first_index`` …) in float64 NumPy; per-batch sums.

    ``record``: an object with ``scatter(ids, mu)`` (photon ids counted from ``first_index`` = 0,
    cosines of the scattering angles of the photons that scattered in this event),
    ``screen(ids, bins, weights, orders)`` (photons that reach a screen bin; the weights carry the
    scene's screen response T at the hit's incidence angle, as the radial tally does) and
    ``end_chunk(first, count)``; :mod:`phasecat.pipelines.photon.paths` uses it to keep the paths of
    the photons.  A ``scene.screen_response`` weights the radial tally only, as in the OpenCL kernel.

    ``force_order2`` (a slab whose bottom is index-matched, no side walls): a photon of order ≤ 1 that
    moves down scatters before the bottom — its free path drawn from the exponential truncated at the
    bottom, its weight × the chance 1 − e^(−σt·d) of that — since the branch that does not scatter
    leaves through the bottom with order ≤ 1.  The tallies of order ≥ 2 (radial and recorded paths)
    stay unbiased with far more paths per photon in a thin medium; those of orders 0 and 1 and the
    scalar sums no longer hold those branches.
    """
    rng = np.random.Generator(np.random.Philox(key=[int(seed) & 0xFFFFFFFFFFFFFFFF, int(first_index)]))
    bins = scene.bins
    out = BatchTallies.zeros(bins)
    L = scene.depth_mm
    st = medium.sigma_t
    absorb = (st - medium.sigma_s) / st if st > 0 else 0.0
    table = phase_table_one_minus_mu(medium.phase, table_n) if phase_kind(medium.phase) == 2 else None
    n_med = scene.n_medium
    tank = scene.tank.code
    ta, tb = scene.tank.extents()
    r_max = float(scene.r_max_mm or 0.0)
    w0 = 1.0 - scene.specular_reflectance
    screen_w = None if scene.screen_response is None else np.asarray(scene.screen_response, np.float64)
    if force_order2 and not (tank == 0 and scene.n_below == n_med):
        raise ValueError(f"force_order2 = True needs a slab with an index-matched bottom (tank {tank}, "
                         f"n_below {scene.n_below}, n_medium {n_med})")
    done = 0
    while done < photons:
        m = min(chunk, photons - done)
        idx = first_index + done + np.arange(m)
        batch = idx % NBATCH
        x, y = _entry_points(scene.beam, rng, m)
        z = np.zeros(m)
        ux, uy, uz = np.zeros(m), np.zeros(m), np.ones(m)
        w = np.full(m, w0)
        nscat = np.zeros(m, dtype=np.int64)
        events = np.zeros(m, dtype=np.int64)
        sleft = np.zeros(m)
        live = np.arange(m)
        while live.size:
            k = live.size
            u0r, u1, u2, u3 = rng.random((4, k))
            u0 = 1.0 - u0r  # (0, 1]
            xs, ys, zs = x[live], y[live], z[live]
            uxs, uys, uzs = ux[live], uy[live], uz[live]
            sl = np.where(sleft[live] > 0, sleft[live], -np.log(u0))
            ws = w[live]
            if force_order2:
                sl, ws = _forced_free_path(nscat[live] <= 1, zs, uzs, u0r, sl, ws, L=L, st=st)
            with np.errstate(divide="ignore", invalid="ignore"):
                d = sl / st if st > 0 else np.full(k, np.inf)
                down = uzs > 0
                dz = np.where(np.abs(uzs) > 1e-300, np.where(down, L - zs, -zs) / uzs, np.inf)
                dz = np.maximum(dz, 0.0)
                dw = _wall_distance(tank, ta, tb, xs, ys, uxs, uys)
            hitz = (dz <= d) & (dz <= dw)
            hitw = ~hitz & (dw < d)
            inter = ~hitz & ~hitw
            dm = np.minimum(d, np.minimum(dz, dw))
            xs = xs + dm * uxs
            ys = ys + dm * uys
            zs = np.where(hitz, np.where(down, L, 0.0), np.clip(zs + dm * uzs, 0.0, L))
            sleft[live] = np.where(inter, 0.0, np.maximum(sl - dm * st, 0.0))
            if scene.matched:
                refl = np.zeros(k, dtype=bool)
            else:
                n_out = np.where(down, scene.n_below, scene.n_above)
                refl = u1 < _fresnel(n_med, n_out, np.abs(uzs))
            esc = hitz & ~refl
            uzs = np.where(hitz & refl, -uzs, uzs)
            dwt = np.where(inter, ws * absorb, 0.0)
            np.add.at(out.scalars[:, 3], batch[live], dwt)
            ws = ws - dwt
            # scattering
            om, ct = sample_one_minus_mu(medium, u2, table)
            nux, nuy, nuz = _scattered_direction(uxs, uys, uzs, om, ct, u3)
            uxs = np.where(inter, nux, uxs)
            uys = np.where(inter, nuy, uys)
            uzs = np.where(inter, nuz, uzs)
            ns = nscat[live] + inter
            if record is not None and inter.any():
                record.scatter(done + live[inter], ct[inter])
            # roulette
            rr = inter & (ws < WEIGHT_THRESHOLD)
            ws = np.where(rr, np.where(u1 < ROULETTE_CHANCE, ws / ROULETTE_CHANCE, 0.0), ws)
            ev = events[live] + 1
            top = esc & ~down
            bot = esc & down
            b = batch[live]
            np.add.at(out.scalars[:, 0], b[top], ws[top])
            np.add.at(out.scalars[:, 1], b[bot & (ns == 0)], ws[bot & (ns == 0)])
            np.add.at(out.scalars[:, 2], b[bot & (ns > 0)], ws[bot & (ns > 0)])
            truncated = (ev >= max_events) & ~esc & ~hitw
            np.add.at(out.scalars[:, 4], b[hitw], ws[hitw])
            np.add.at(out.scalars[:, 5], b[truncated], ws[truncated])
            hits = _tally_screen(out, b, ns, xs, ys, uzs, ws, bot, r_max=r_max, bins=bins, screen_w=screen_w)
            if hits is not None and record is not None:
                binned, ib, wb = hits
                record.screen(done + live[binned], ib, wb, ns[binned])
            dead = esc | hitw | truncated | (ws <= 0.0)
            np.add.at(out.photons, b[dead], 1)
            x[live], y[live], z[live] = xs, ys, zs
            ux[live], uy[live], uz[live] = uxs, uys, uzs
            w[live], nscat[live], events[live] = ws, ns, ev
            live = live[~dead]
        if record is not None:
            record.end_chunk(done, m)
        done += m
    return out
