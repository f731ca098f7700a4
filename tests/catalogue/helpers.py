"""Shared helpers of the catalogue tests (tables, tokens, a live uvicorn server)."""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np

from schemas import PhaseFit, PhaseFunctionTable, Provenance

TOKENS = "writer-token-7f3a:read,write;reader-token-91c2:read"
WRITE = {"Authorization": "Bearer writer-token-7f3a"}
READ = {"Authorization": "Bearer reader-token-91c2"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def hg_table(g: float, channel: str = "R", *, n: int = 721, noise: float = 0.05, seed: int = 0) -> PhaseFunctionTable:
    """A Henyey–Greenstein table on a θ grid refined near the forward peak, with σ and a measured mask."""
    x = np.linspace(0.0, 1.0, n)
    theta = math.pi * x**2  # dense near θ = 0 where the peak is
    mu = np.cos(theta)
    p = (1 - g * g) / (4 * math.pi * (1 + g * g - 2 * g * mu) ** 1.5)
    rng = np.random.default_rng(seed)
    p = p * (1 + 1e-6 * rng.standard_normal(n))  # distinct content per seed, still normalised
    measured = (theta > math.radians(2)) & (theta < math.radians(50))
    fit = PhaseFit(model="hg", params={"g": g}, theta_range=(0.035, 0.87), residual_rms_log=0.01, n_points=int(measured.sum()))
    return PhaseFunctionTable(
        channel=channel,
        theta=theta.tolist(),
        values=p.tolist(),
        sigma=(noise * p).tolist(),
        measured=measured.tolist(),
        g=g,
        fits=[fit],
        provenance=Provenance(source="synthetic-truth", method="hg", campaign="test-campaign", rig_id="rig-a"),
    )


# ---------------------------------------------------------------- live HTTP server


class LiveServer:
    def __init__(self, app: object) -> None:
        import uvicorn

        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        # log_config=None: uvicorn's loggers propagate to the root logger, where caplog sees them.
        config = uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="info", log_config=None, access_log=True)
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> LiveServer:
        self.thread.start()
        deadline = time.monotonic() + 30
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.02)
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=15)
