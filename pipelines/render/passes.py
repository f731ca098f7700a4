"""Samples in passes: per-pixel running sums, the noise estimate, and when to stop adding passes.

Samples are taken in passes of equal size with different seeds; the pass-to-pass variance gives each
pixel's standard error.  ``rel_noise`` is either the relative standard error of the image mean
(``noise_metric="mean"``) or the rms standard error of the pixels relative to the image mean
(``"pixel"``, what the eye sees).  With ``target_rel_noise`` passes continue until it is reached or
``max_samples`` is spent.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .media import CHANNELS, PhaseGroup

FloatArray = NDArray[np.float64]

#: an adaptive render stops no earlier than this many passes: fewer miss the rare bright paths of a
#: heavy-tailed pixel distribution and underestimate the noise (bench/bench_render.py)
MIN_ADAPTIVE_PASSES = 16


def _pass_seed(seed: int, k: int) -> int:
    # the same seeds for every group: common random numbers keep the channels' noise correlated (less chroma noise)
    return int(np.random.SeedSequence([int(seed), int(k)]).generate_state(1, dtype=np.uint32)[0])


def _split_samples(samples: int, notes: list[str]) -> tuple[int, int]:
    """(passes, samples per pass) of the first round of ``samples`` samples per pixel.

    At most 8 passes, so ``samples`` may be rounded to a multiple of the pass count; ``notes`` says when.
    """
    passes0 = min(8, samples)
    spp_pass = max(1, round(samples / passes0))
    if passes0 * spp_pass != samples:
        notes.append(f"samples {samples} rounded to {passes0} passes × {spp_pass} = {passes0 * spp_pass} per pixel")
    return passes0, spp_pass


@dataclass
class _Accumulator:
    """Running per-pixel sums over passes (float64): mean and pass-to-pass variance."""

    shape: tuple[int, int]
    n: int = 0
    s1: FloatArray = field(init=False)
    s2: FloatArray = field(init=False)
    t2: FloatArray = field(init=False)  # squares of the per-pixel channel sum (channels are correlated)

    def __post_init__(self) -> None:
        h, w = self.shape
        self.s1 = np.zeros((h, w, 3))
        self.s2 = np.zeros((h, w, 3))
        self.t2 = np.zeros((h, w))
        self._tsum = np.zeros((h, w))

    def add(self, img: FloatArray) -> None:
        self.n += 1
        self.s1 += img
        self.s2 += img * img
        t = img.sum(axis=2)
        self._tsum += t
        self.t2 += t * t

    def mean(self) -> FloatArray:
        return self.s1 / max(self.n, 1)

    def noise(self) -> tuple[float | None, float | None]:
        """(relative SE of the image mean, rms pixel SE / image mean); None with fewer than 2 passes."""
        k = self.n
        if k < 2:
            return None, None
        m = self.mean()
        mu = float(m.mean())
        if mu <= 0:
            return 0.0, 0.0
        var_px = np.maximum(self.s2 - k * m * m, 0.0) / (k - 1) / k  # variance of each pixel's mean
        tm = self._tsum / k
        var_t = np.maximum(self.t2 - k * tm * tm, 0.0) / (k - 1) / k
        npx = m.shape[0] * m.shape[1]
        se_mean = math.sqrt(float(var_t.sum())) / (3.0 * npx)
        se_pix = math.sqrt(float(var_px.mean()))
        return se_mean / mu, se_pix / mu


class _PassLoop:
    """Renders passes of every group's scene into one accumulator, the same seeds for every group.

    ``k`` counts the passes rendered, ``history`` holds (samples, rel_noise) after each noise check and
    ``planned`` the samples per pixel the current round aims at (what ``progress`` reports).
    ``time_budget_s`` (s, from ``t0``, a ``time.perf_counter()`` reading) stops a round early.
    """

    def __init__(
        self,
        mi: Any,
        scenes: Sequence[Any],
        groups: Sequence[PhaseGroup],
        shape: tuple[int, int],
        *,
        seed: int,
        spp_pass: int,
        noise_metric: str,
        t0: float,
        time_budget_s: float | None,
        progress: Callable[[str, int, int], None] | None,
    ) -> None:
        self.mi = mi
        self.scenes = scenes
        self.plane_of: dict[int, int] = {}  # image plane (channel index) → the group whose render fills it
        for gi, grp_info in enumerate(groups):
            for name in grp_info.channels:
                self.plane_of[CHANNELS.index(name)] = gi
        self.shape = shape
        self.seed = seed
        self.spp_pass = spp_pass
        self.noise_metric = noise_metric
        self.t0 = t0
        self.time_budget_s = time_budget_s
        self.progress = progress
        self.acc = _Accumulator(shape)
        self.history: list[tuple[int, float]] = []
        self.k = 0
        self.planned = 0

    def run_pass(self) -> None:
        """Render pass ``k`` of every group, add the assembled image to the sums, count it."""
        height, width = self.shape
        k = self.k
        img = np.empty((height, width, 3))
        seedk = _pass_seed(self.seed, k)
        rendered: dict[int, FloatArray] = {}
        for gi, sc in enumerate(self.scenes):
            rendered[gi] = np.asarray(self.mi.render(sc, seed=seedk, spp=self.spp_pass), dtype=np.float64)[..., :3]
        for c in range(3):
            img[..., c] = rendered[self.plane_of[c]][..., c]
        if not np.all(np.isfinite(img)):
            raise RuntimeError("the renderer returned non-finite pixel values")
        self.acc.add(img)
        if self.progress is not None:
            self.progress("render", (k + 1) * self.spp_pass, max(self.planned, (k + 1) * self.spp_pass))
        self.k = k + 1

    def metric(self) -> float | None:
        """The chosen noise metric of the sums so far (None before the second pass)."""
        m, p = self.acc.noise()
        return m if self.noise_metric == "mean" else p

    def out_of_time(self) -> bool:
        """Whether the time budget is spent (never before the first pass)."""
        return (
            self.time_budget_s is not None and self.k >= 1 and time.perf_counter() - self.t0 > float(self.time_budget_s)
        )

    def run_first(self, passes: int, notes: list[str]) -> float | None:
        """The first round of ``passes`` passes (fewer when the time budget runs out); the noise after it."""
        self.planned = passes * self.spp_pass
        for _ in range(passes):
            if self.out_of_time():
                notes.append(
                    f"time budget {self.time_budget_s:g} s spent after {self.k * self.spp_pass} of "
                    f"{passes * self.spp_pass} samples"
                )
                break
            self.run_pass()
        cur = self.metric()
        if cur is not None:
            self.history.append((self.k * self.spp_pass, cur))
        return cur

    def refine(self, cur: float | None, target: float, cap: int, passes0: int, notes: list[str]) -> bool:
        """Add passes until the noise ``cur`` of the first round reaches ``target``; whether it did.

        At least :data:`MIN_ADAPTIVE_PASSES` passes; no more than ``cap`` samples per pixel (nor than the
        first round's ``passes0`` passes) and none once the time budget is spent.  ``notes`` says why the
        target was missed.
        """
        spp_pass = self.spp_pass
        max_passes = max(passes0, cap // spp_pass)
        timed_out = False
        while cur is not None and (cur > target or self.k < MIN_ADAPTIVE_PASSES) and self.k < max_passes and not timed_out:
            # noise ∝ 1/√passes: aim a little past the prediction, at most doubling per step
            need = max(math.ceil(self.k * (cur / target) ** 2 * 1.1), MIN_ADAPTIVE_PASSES)
            batch = max(1, min(need - self.k, self.k, max_passes - self.k))
            self.planned = (self.k + batch) * spp_pass
            for _ in range(batch):
                if self.out_of_time():
                    timed_out = True
                    break
                self.run_pass()
            cur = self.metric()
            assert cur is not None
            self.history.append((self.k * spp_pass, cur))
            self.planned = self.k * spp_pass
        converged = cur is not None and cur <= target
        if cur is None:
            notes.append("a single pass gives no noise estimate: target_rel_noise not checked")
        elif not converged and timed_out:
            notes.append(f"time budget {self.time_budget_s:g} s spent at rel_noise {cur:.3g} > target {target:.3g}")
        elif not converged:
            notes.append(f"max_samples = {cap} reached at rel_noise {cur:.3g} > target {target:.3g}")
        return converged
