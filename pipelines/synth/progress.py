"""Progress of a synthesis: one :class:`SynthStep` per step, reported to a callback (the command line
draws bars from them; a caller without a callback pays nothing)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class SynthStep:
    """How far one stage of :func:`~phasecat.pipelines.synth.synthesize_campaign_frame` has come.

    ``stage``: ``"single scattering"`` (E1 per distinct channel), ``"multiple scattering"`` (photons
    traced), ``"screen"`` (the irradiance on the sensor), ``"exposures"`` (frames exposed, darks
    included); ``done`` out of ``total`` in ``unit`` (``channel``, ``photon``, ``image``, ``frame``).
    Each stage reports ``done = 0`` first and ``done = total`` last.
    """

    stage: str
    done: int
    total: int
    unit: str


SynthProgress = Callable[[SynthStep], None]


def report(progress: SynthProgress | None, stage: str, done: int, total: int, unit: str) -> None:
    """Send one step to ``progress`` when there is one."""
    if progress is not None:
        progress(SynthStep(stage=stage, done=done, total=total, unit=unit))
