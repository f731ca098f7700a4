"""Recorded photon paths: multiply scattered screen irradiance for any nearby phase function, and its
derivative with respect to the phase function, from one run of the float64 reference tracer.

For a fixed slab (depth, σt, σs, boundaries, beam) a photon that reaches the screen after n ≥ 2
scattering events with angles θ_1 … θ_n, traced with the phase function p_sim, carries the weight w
(implicit capture, roulette).  The same path under another normalised phase function p has the
probability density Π_k p(θ_k)/p_sim(θ_k) times as large, everything else (free paths, azimuths,
boundaries) being equal, so

    E_ms(p)[bin] = 1/(N·area) Σ_{paths in bin} w · Π_k p(θ_k)/p_sim(θ_k)

is an unbiased estimate of the screen irradiance of every order ≥ 2 under p (perturbation Monte
Carlo).  With a scene screen response, w holds T at the path's incidence angle on the screen (the
OpenCL tally's rule): T does not depend on p, so the ratios and the Jacobian below carry it as is.  It is exact at p = p_sim and its variance grows with the spread of the path ratios, which
:meth:`PathSample.effective_fraction` measures: retrace when it drops.  With x = N_x·p the
phase function in data units (N_x = ∫x dω the data scale), M(x) = N_x/σs · E_ms(x/N_x) is
homogeneous of degree 1 in x and

    ∂M/∂x_j = 1/σs · Σ_paths w·r · [Σ_k h_j(θ_k)/p(θ_k) + (1 − n)·ω_j],   ω_j = ∫ h_j dω,

for hat functions h_j on θ nodes (:meth:`PathSample.jacobian` returns the two sums per bin).  The
same paths give every iteration the same random numbers, so a change between two evaluations is
the change of p, not Monte Carlo noise.

Units: mm, mm⁻¹, radians, irradiance per unit beam power in mm⁻².
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .reference import run_reference
from .scene import Medium, SlabScene
from .tally import NBATCH

__all__ = ["PathSample", "trace_paths"]


def _tally(index: np.ndarray, weights: np.ndarray, size: int) -> np.ndarray:
    """Σ weights per index in ``[0, size)`` as float64.  ``np.bincount`` of an empty ``index`` returns
    int64 zeros even with weights, and an in-place float sum into that array then raises: a selection
    with no event (a measured range narrower than the spacing of the recorded angles, no path reaching
    a bin) must give float zeros like any other."""
    return np.bincount(index, weights=weights, minlength=size).astype(np.float64, copy=False)


#: The ``phase`` of joined samples (:meth:`PathSample.extended`): no single phase function traced them,
#: so every evaluation reweights.
_MIXED = object()


class _Recorder:
    """Collects the scattering angles of every photon and keeps those of the photons of order ≥ 2
    that reach a screen bin (the hooks of :func:`run_reference`)."""

    def __init__(self, first_index: int) -> None:
        self.first = int(first_index)
        self._ev_id: list[np.ndarray] = []
        self._ev_mu: list[np.ndarray] = []
        self._sc: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.ev_path: list[np.ndarray] = []
        self.ev_mu: list[np.ndarray] = []
        self.p_id: list[np.ndarray] = []
        self.p_bin: list[np.ndarray] = []
        self.p_w: list[np.ndarray] = []
        self.p_n: list[np.ndarray] = []
        self.n_paths = 0

    def scatter(self, ids: np.ndarray, mu: np.ndarray) -> None:
        self._ev_id.append(np.asarray(ids, np.int64))
        self._ev_mu.append(np.asarray(mu, np.float64))

    def screen(self, ids: np.ndarray, bins: np.ndarray, weights: np.ndarray, orders: np.ndarray) -> None:
        keep = np.asarray(orders) >= 2
        if keep.any():
            self._sc.append((np.asarray(ids)[keep], np.asarray(bins)[keep], np.asarray(weights)[keep],
                             np.asarray(orders)[keep]))

    def end_chunk(self, first: int, count: int) -> None:
        ev_id = np.concatenate(self._ev_id) if self._ev_id else np.zeros(0, np.int64)
        ev_mu = np.concatenate(self._ev_mu) if self._ev_mu else np.zeros(0)
        self._ev_id, self._ev_mu = [], []
        if not self._sc:
            return
        ids = np.concatenate([s[0] for s in self._sc])
        bins = np.concatenate([s[1] for s in self._sc])
        w = np.concatenate([s[2] for s in self._sc])
        n = np.concatenate([s[3] for s in self._sc])
        self._sc = []
        # a photon reaches the screen once: its path number, by chunk-local photon id
        slot = np.full(count, -1, np.int64)
        slot[ids - first] = self.n_paths + np.arange(ids.size)
        path = slot[ev_id - first]
        use = path >= 0
        self.ev_path.append(path[use].astype(np.int32))
        self.ev_mu.append(ev_mu[use])
        self.p_id.append(ids + self.first)
        self.p_bin.append(bins.astype(np.int32))
        self.p_w.append(w)
        self.p_n.append(n.astype(np.int32))
        self.n_paths += ids.size


@dataclass
class PathSample:
    """Paths of order ≥ 2 that reached the screen (see the module docstring).

    ``path_*``: one entry per path (screen bin, weight, order, batch = photon index mod NBATCH);
    ``event_path``/``event_theta``: one entry per scattering event of those paths (rad);
    ``sim_pdf``: p_sim at every event (sr⁻¹); ``photons``: photons traced in all.
    """

    r_edges_mm: np.ndarray
    photons: int
    path_bin: np.ndarray
    path_weight: np.ndarray
    path_order: np.ndarray
    path_batch: np.ndarray
    event_path: np.ndarray
    event_theta: np.ndarray
    sim_pdf: np.ndarray
    phase: Any

    @property
    def bins(self) -> int:
        return int(self.r_edges_mm.size - 1)

    def _area(self) -> np.ndarray:
        return math.pi * np.diff(self.r_edges_mm**2)

    def __post_init__(self) -> None:
        self._grid: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._pdf_cache: tuple[Any, np.ndarray] | None = None
        self._node_cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._ratio_cache: tuple[Any, np.ndarray] | None = None

    def extended(self, more: PathSample) -> PathSample:
        """These paths and ``more`` (other photons of the same scene, e.g. traced with another phase
        function): one sample of ``photons`` + ``more.photons`` photons.  Every path keeps the phase
        function it was traced with (``sim_pdf`` per event), so the reweighted sums stay unbiased."""
        if not np.array_equal(self.r_edges_mm, more.r_edges_mm):
            raise ValueError("more.r_edges_mm: the paths to join must share the screen bins")
        return PathSample(
            r_edges_mm=self.r_edges_mm, photons=self.photons + more.photons,
            path_bin=np.concatenate([self.path_bin, more.path_bin]),
            path_weight=np.concatenate([self.path_weight, more.path_weight]),
            path_order=np.concatenate([self.path_order, more.path_order]),
            path_batch=np.concatenate([self.path_batch, more.path_batch]),
            event_path=np.concatenate([self.event_path, more.event_path + self.path_weight.size]).astype(np.int32),
            event_theta=np.concatenate([self.event_theta, more.event_theta]),
            sim_pdf=np.concatenate([self.sim_pdf, more.sim_pdf]), phase=_MIXED,
        )

    def _node_positions(self, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(interval j, fraction f) of every event between the θ ``nodes`` (kept while the nodes stay)."""
        if self._node_cache is None or not np.array_equal(self._node_cache[0], nodes):
            th = self.event_theta
            j = np.clip(np.searchsorted(nodes, th) - 1, 0, nodes.size - 2)
            f = np.clip((th - nodes[j]) / (nodes[j + 1] - nodes[j]), 0.0, 1.0)
            self._node_cache = (nodes.copy(), j, f)
        return self._node_cache[1], self._node_cache[2]

    def event_pdf(self, phase: Any) -> np.ndarray:
        """``phase``'s pdf at every event (sr⁻¹).  A tabulated phase function on the same θ grid as
        the last one reuses the events' segment positions (tables of one extraction share the grid)."""
        if phase is None or phase is self.phase:
            return self.sim_pdf
        if self._pdf_cache is not None and self._pdf_cache[0] is phase:
            return self._pdf_cache[1]
        xs, ps, z = (getattr(phase, a, None) for a in ("_x", "_p", "_z"))
        if isinstance(xs, np.ndarray) and isinstance(ps, np.ndarray) and isinstance(z, np.ndarray):
            if self._grid is None or not np.array_equal(self._grid[0], xs):
                xe = 2.0 * np.sin(0.5 * self.event_theta) ** 2  # 1 − μ without cancellation
                k = np.clip(np.searchsorted(xs, xe, side="right") - 1, 0, xs.size - 2)
                t = np.clip((xe - xs[k]) / (xs[k + 1] - xs[k]), 0.0, 1.0)
                self._grid = (xs.copy(), k, t)
            _, k, t = self._grid
            pa, pb = ps[k], ps[k + 1]
            zk = z[k]
            lin = np.isnan(zk)
            with np.errstate(divide="ignore", invalid="ignore"):
                pdf = np.where(lin, pa + (pb - pa) * t, pa * np.exp(np.where(lin, 0.0, zk) * t))
        else:
            pdf = np.asarray(phase.pdf(self.event_theta), float)
        self._pdf_cache = (phase, pdf)
        return pdf

    def ratios(self, phase: Any = None) -> np.ndarray:
        """Per path Π_k p(θ_k)/p_sim(θ_k) for the normalised phase model ``phase`` (1 for None)."""
        if phase is None or phase is self.phase:
            return np.ones(self.path_weight.size)
        if self._ratio_cache is not None and self._ratio_cache[0] is phase:
            return self._ratio_cache[1]
        pdf = self.event_pdf(phase)
        with np.errstate(divide="ignore"):
            lr = np.log(np.maximum(pdf, 1e-300)) - np.log(np.maximum(self.sim_pdf, 1e-300))
        s = _tally(self.event_path, lr, self.path_weight.size)
        r = np.exp(np.clip(s, -700.0, 50.0))
        self._ratio_cache = (phase, r)
        return r

    def effective_fraction(self, ratios: np.ndarray) -> float:
        """Effective sample size of the reweighted paths over that of the traced ones (1 at p_sim)."""
        w = self.path_weight
        wr = w * ratios
        a = float(np.sum(wr)) ** 2 / max(float(np.sum(wr * wr)), 1e-300)
        b = float(np.sum(w)) ** 2 / max(float(np.sum(w * w)), 1e-300)
        return a / b if b > 0 else 0.0

    def irradiance(self, phase: Any = None, *, ratios: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """E_ms per bin (mm⁻² per unit beam power) under ``phase`` and its batch-means standard error."""
        r = self.ratios(phase) if ratios is None else ratios
        key = self.path_batch.astype(np.int64) * self.bins + self.path_bin
        sums = _tally(key, self.path_weight * r, NBATCH * self.bins).reshape(NBATCH, self.bins)
        n = float(self.photons)
        mean = sums.sum(axis=0) / n
        # batches hold photons index ≡ b (mod NBATCH): equal sizes up to one photon
        cnt = np.full(NBATCH, n / NBATCH)
        dev = (sums - mean[None, :] * cnt[:, None]) / n
        se = np.sqrt(NBATCH / (NBATCH - 1.0) * np.sum(dev * dev, axis=0))
        area = self._area()
        return mean / area, se / area

    def jacobian(self, nodes: np.ndarray, phase: Any = None, *, ratios: np.ndarray | None = None,
                 theta_range: tuple[float, float] | None = None,
                 extend_ends: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(H, C): H[bin, j] = Σ w·r·Σ_k h_j(θ_k)/p(θ_k) and C[bin] = Σ w·r·(1 − n), each per photon
        and screen area, for hat functions h_j on the increasing θ ``nodes`` (rad) restricted to
        ``theta_range`` (default: the nodes' span).  Events outside that range do not enter H, or
        with ``extend_ends`` enter the first / last node of the range as if p there scaled with the
        value at that node (h = p(θ)/p(θ_end): a fill matched to the curve at its boundary)."""
        nodes = np.asarray(nodes, float)
        r = self.ratios(phase) if ratios is None else ratios
        lo, hi = theta_range if theta_range is not None else (float(nodes[0]), float(nodes[-1]))
        th_all = self.event_theta
        pdf_all = self.event_pdf(phase)
        inside = (th_all >= lo) & (th_all <= hi)
        ev_path = self.event_path[inside]
        pdf = pdf_all[inside]
        a = self.path_weight[ev_path] * r[ev_path] / np.maximum(pdf, 1e-300)
        j_all, f_all = self._node_positions(nodes)
        j, f = j_all[inside], f_all[inside]
        b = self.path_bin[ev_path].astype(np.int64)
        nn = nodes.size
        size = self.bins * nn
        H = _tally(b * nn + j, a * (1.0 - f), size) + _tally(b * nn + j + 1, a * f, size)
        if extend_ends:
            ref = phase if phase is not None else self.phase
            if ref is _MIXED:
                raise ValueError("phase = None: joined paths were traced with several phase functions; name one")
            for sel_ev, t_end in ((th_all < lo, lo), (th_all > hi, hi)):
                if not sel_ev.any():
                    continue
                k = int(np.argmin(np.abs(nodes - t_end)))
                p_end = max(float(np.asarray(ref.pdf(np.array([t_end])), float)[0]), 1e-300)
                ep = self.event_path[sel_ev]
                H += _tally(self.path_bin[ep].astype(np.int64) * nn + k, self.path_weight[ep] * r[ep] / p_end, size)
        H = H.reshape(self.bins, nn)
        C = _tally(self.path_bin, self.path_weight * r * (1.0 - self.path_order), self.bins)
        area = self._area()
        n = float(self.photons)
        return H / (n * area[:, None]), C / (n * area)


def trace_paths(scene: SlabScene, medium: Medium, *, photons: int, seed: int, first_index: int = 0,
                forced: bool = False) -> PathSample:
    """Trace ``photons`` photons of ``medium`` with the float64 reference tracer and keep the paths of
    the photons that reach the screen after two or more scattering events.  ``forced``: every photon
    scatters at least twice before it may leave through the bottom (``force_order2`` of
    :func:`run_reference`): the same expectation, many more paths per photon in a thin medium."""
    rec = _Recorder(first_index)
    run_reference(scene, medium, photons=int(photons), seed=int(seed), first_index=int(first_index), record=rec,
                  force_order2=bool(forced))

    def cat(parts: list[np.ndarray], dtype: Any) -> np.ndarray:
        return np.concatenate(parts).astype(dtype, copy=False) if parts else np.zeros(0, dtype)

    ev_path = cat(rec.ev_path, np.int32)
    mu = cat(rec.ev_mu, np.float64)
    theta = np.arccos(np.clip(mu, -1.0, 1.0))
    pdf = np.asarray(medium.phase.pdf(theta), float) if theta.size else np.zeros(0)
    p_id = cat(rec.p_id, np.int64)
    return PathSample(
        r_edges_mm=scene.r_edges_mm, photons=int(photons), path_bin=cat(rec.p_bin, np.int32),
        path_weight=cat(rec.p_w, np.float64), path_order=cat(rec.p_n, np.int32),
        path_batch=(p_id % NBATCH).astype(np.int16), event_path=ev_path, event_theta=theta, sim_pdf=pdf,
        phase=medium.phase,
    )
