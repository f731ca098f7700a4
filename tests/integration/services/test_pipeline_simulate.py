"""The photon queue: a SimulationRequest through a real worker process (PyOpenCL initialised after the fork)."""

from __future__ import annotations

from pathlib import Path

import pytest

from phasecat.schemas import ChannelScene, SimulationRequest, SimulationResult
from phasecat.services.stores import open_store
from phasecat.services.worker.app import client_app
from phasecat.testing.servers import settings_for, wait_for, worker, worker_ready

pytestmark = [pytest.mark.integration]


def test_simulation_task_stores_one_result(tmp_path: Path, embedded_env: dict[str, str]) -> None:
    s = settings_for(embedded_env)
    req = SimulationRequest(depth_mm=10.0, photons=20_000, seed=3, engine="mc", bins=20, r_max_mm=20.0,
                            channels=[ChannelScene(channel="R", sigma_t=0.1, sigma_s=0.09, phase="hg:0.8")])
    w = worker(embedded_env, tmp_path / "worker.log", queues="photon", concurrency=1)
    try:
        wait_for(lambda: worker_ready(w), timeout=60, what="worker ready")
        app = client_app(s)
        first = app.send_task("phasecat.simulate", args=[req.model_dump(mode="json")], queue="photon")
        out = first.get(timeout=120)
        assert out["created"] is True
        again = app.send_task("phasecat.simulate", args=[req.model_dump(mode="json")], queue="photon").get(timeout=60)
        assert again == dict(out, created=False), "a repeated request finds its result"
        store = open_store(s.store.url)
        assert list(store.list_keys("results/simulation/")) == [out["object_key"]]
        result = SimulationResult.model_validate_json(store.get_bytes(out["object_key"]))
        assert result.photons >= 20_000 and result.channels[0].channel.value == "R"
        assert result.result_key == out["result_key"]
    finally:
        w.stop()
