"""How the Gauss–Newton fit (:mod:`.fit`) spends its photons: the default schedule and the one of
extract-1.3.0, selectable for side-by-side comparisons (``bench/bench_ms_cost.py``)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Schedule:
    """How the fit spends its photons.

    ``forced``: the path traces force every photon to scatter twice before it may leave through the
    bottom (:func:`phasecat.pipelines.photon.paths.trace_paths`): the same E_ms and Jacobian in
    expectation, many times the paths per photon where the medium is thin.
    ``scout_divisor``: the first trace has ``photons`` / this many photons (0: the extract-1.3.0 rule,
    :data:`.fit.START_PHOTON_FRACTION` of the final count, at least ``photons`` / 4).
    ``jump``: once the steps fall to the noise, the next trace has the final count at once (instead of
    4 × the last) and joins the paths already traced (:meth:`~phasecat.pipelines.photon.paths.PathSample.
    extended`) while their reweighting keeps :data:`.fit.MIN_EFFECTIVE_FRACTION`; the final count follows
    every trace below it, and at least two traces are made (the last at a curve the steps moved to).
    ``max_sigma_s_l``, ``min_scout``: the schedule holds for σs·L below the first and a scout of at least
    the second many photons; otherwise the fit runs under :data:`LEGACY` (:func:`for_medium`).
    """

    name: str
    forced: bool
    scout_divisor: int = 0
    jump: bool = False
    target_paths: int = 250_000
    noise_ratio: float = 0.3
    join: bool = True
    max_sigma_s_l: float = float("inf")
    min_scout: int = 0

    def describe(self) -> str:
        """One line for reports and benches."""
        if not self.forced:
            return "analogue paths, photons × 4 per retrace"
        return (f"below σs·L = {self.max_sigma_s_l:g} paths forced to a second scattering, a scout trace of "
                f"photons / {self.scout_divisor}, then the final count at once, the scout's paths joined; denser "
                "media as in extract-1.3.0")


#: The schedule of extract-1.3.0 (analogue paths): kept selectable for side-by-side comparisons.
LEGACY = Schedule("legacy", forced=False, target_paths=250_000, noise_ratio=0.3)
#: The default.
#: Below σs·L = 0.3 only: at 0.95 (HG 0.9, σt·L = 1) the forced paths add only ~2× the paths per photon and
#: the scout-and-jump schedule left twice the shape error of the ×4 ladder on each of three frames; at
#: 0.475 it was 16 % above it on one frame (three tracer seeds).  A scout of fewer than 50 000 photons
#: (``ms_photons`` < 400 000) is itself noise: on a 300 × 200 frame with 20 000 photons (HG 0.9, σt·L =
#: 0.1) the fit converged with g 1–3 % off and a g_std of 0.0005, where the ladder says it did not
#: converge.  The noise ratio is below the old 0.3: the channels it binds are the cheap ones.
LEAN = Schedule("lean", forced=True, scout_divisor=8, jump=True, max_sigma_s_l=0.3, min_scout=50_000,
                noise_ratio=0.2)
#: Per thread (and task): extractions in other threads keep their own.
_CURRENT: ContextVar[Schedule] = ContextVar("ms_schedule", default=LEAN)


def for_medium(sigma_s_l: float, photons: int) -> Schedule:
    """The schedule for a medium of σs·L = ``sigma_s_l`` fitted with ``photons`` per early trace under the
    current one: itself, or :data:`LEGACY` beyond its ``max_sigma_s_l`` or below its ``min_scout``."""
    sched = current()
    scout = photons // sched.scout_divisor if sched.scout_divisor > 0 else photons
    return sched if sigma_s_l < sched.max_sigma_s_l and scout >= sched.min_scout else LEGACY


def current() -> Schedule:
    """The schedule the fit uses now (:data:`LEAN` unless inside :func:`use_schedule`)."""
    return _CURRENT.get()


@contextlib.contextmanager
def use_schedule(schedule: Schedule) -> Iterator[None]:
    """Run the fits inside the ``with`` block under ``schedule``."""
    if not isinstance(schedule, Schedule):
        raise ValueError(f"schedule = {schedule!r} must be a Schedule (LEAN or LEGACY)")
    token = _CURRENT.set(schedule)
    try:
        yield
    finally:
        _CURRENT.reset(token)


def path_count(paths: Any) -> float:
    """Paths for ``target_paths``: their number, or with forced traces (whose weights carry the
    forcing's chances) their effective number (Σw)²/Σw²."""
    w = paths.path_weight
    if not current().forced:
        return float(w.size)
    return float(np.sum(w)) ** 2 / max(float(np.sum(w * w)), 1e-300)


def more_photons(run: Any) -> None:
    """Set the fit's state ``run`` (``n_cur``, ``n_final``, ``paths``, ``grow``) to retrace at its curve with
    more photons: × 4 up to the final count, or (``jump``) the final count with the valid paths joined."""
    if current().jump:
        run.grow = current().join and run.n_final > run.n_cur
        run.n_cur = run.n_final
        if not run.grow:
            run.paths = None
        return
    run.n_cur = min(run.n_final, 4 * run.n_cur)
    run.paths = None
