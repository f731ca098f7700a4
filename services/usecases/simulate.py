"""Simulation: a :class:`SimulationRequest` into a stored :class:`SimulationResult` (:func:`run_simulation`).

The result lives at ``results/simulation/<simulation_key(request, ENGINE_VERSION)>.json``: the engine's
version is part of the key, so a changed photon engine computes anew instead of serving old results.
"""

from __future__ import annotations

from typing import TypedDict

from phasecat.pipelines.photon import ENGINE_VERSION, simulate_request
from phasecat.schemas import SimulationRequest, SimulationResult

from ..keys import result_object_key, simulation_key
from ..stores import ObjectStore
from .results import reuse_or_compute


class SimulationOutcome(TypedDict):
    """Where the result is; a plain mapping, because it is also the task's JSON result."""

    result_key: str
    object_key: str
    created: bool


def run_simulation(req: SimulationRequest, *, store: ObjectStore,
                   engine_version: str = ENGINE_VERSION) -> SimulationOutcome:
    """SimulationRequest → stored SimulationResult (idempotent); returns its key and where it is."""
    key = req.result_key or simulation_key(req, engine_version)

    def compute() -> SimulationResult:
        result = SimulationResult.model_validate(simulate_request(req))
        return result.model_copy(update={"result_key": key})

    _, created = reuse_or_compute(store, "simulation", key, SimulationResult, compute,
                                  metadata={"engine-version": engine_version})
    return {"result_key": key, "object_key": result_object_key("simulation", key), "created": created}
