"""Simulation: :func:`run_simulation` (no Celery) and the thin ``phasecat.simulate`` task (photon queue).

The result lives at ``results/simulation/<simulation_key(request, ENGINE_VERSION)>.json``: the engine's
version is part of the key, so a changed photon engine computes anew instead of serving old results.
"""

from __future__ import annotations

from typing import Any

from celery import Celery

from phasecat.pipelines.photon import ENGINE_VERSION, simulate_request
from phasecat.schemas import SimulationRequest, SimulationResult

from ..keys import result_object_key, simulation_key
from ..stores import ObjectStore
from .base import PipelineTask, reuse_or_compute
from .names import SIMULATE


def run_simulation(req: SimulationRequest, *, store: ObjectStore, engine_version: str = ENGINE_VERSION) -> dict[str, Any]:
    """SimulationRequest → stored SimulationResult (idempotent); returns its key and where it is."""
    key = req.result_key or simulation_key(req, engine_version)

    def compute() -> SimulationResult:
        result = SimulationResult.model_validate(simulate_request(req))
        return result.model_copy(update={"result_key": key})

    _, created = reuse_or_compute(store, "simulation", key, SimulationResult, compute,
                                  metadata={"engine-version": engine_version})
    return {"result_key": key, "object_key": result_object_key("simulation", key), "created": created}


def simulate(task: PipelineTask, request: dict[str, Any]) -> dict[str, Any]:
    """SimulationRequest → stored SimulationResult (photon queue)."""
    return run_simulation(SimulationRequest.model_validate(request), store=task.store)


def register(app: Celery) -> None:
    """Add the simulation task to ``app``."""
    app.task(bind=True, base=PipelineTask, name=SIMULATE)(simulate)
