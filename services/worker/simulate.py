"""The ``phasecat.simulate`` task (photon queue): a thin adapter onto :func:`..usecases.simulate.run_simulation`."""

from __future__ import annotations

from typing import Any

from celery import Celery

from phasecat.schemas import SimulationRequest

from ..usecases.simulate import run_simulation
from .base import PipelineTask
from .names import SIMULATE


def simulate(task: PipelineTask, request: dict[str, Any]) -> dict[str, Any]:
    """SimulationRequest → stored SimulationResult (photon queue)."""
    return dict(run_simulation(SimulationRequest.model_validate(request), store=task.store))


def register(app: Celery) -> None:
    """Add the simulation task to ``app``."""
    app.task(bind=True, base=PipelineTask, name=SIMULATE)(simulate)
