"""Shared helpers of the catalogue tests (tables, tokens, a live uvicorn server)."""

from __future__ import annotations

import glob
import math
import os
import shutil
import socket
import stat
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from phasecat.schemas import PhaseFit, PhaseFunctionTable, Provenance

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


# ---------------------------------------------------------------- PostgreSQL

PG_BIN_GLOB = "/usr/lib/postgresql/*/bin"


def pg_ctl_path() -> str | None:
    found = sorted(glob.glob(f"{PG_BIN_GLOB}/pg_ctl"))
    return found[-1] if found else None


@contextmanager
def postgres_server() -> Iterator[tuple[str, int]]:
    """Start a throw-away PostgreSQL server with pytest-postgresql's executor; yields (host, port).

    PostgreSQL refuses to run as root: under root, ``pg_ctl`` runs through a
    wrapper as the ``postgres`` user, in a data directory that user owns.
    """
    pg_ctl = pg_ctl_path()
    if pg_ctl is None:
        raise RuntimeError(f"PostgreSQL server binaries not found ({PG_BIN_GLOB}/pg_ctl)")
    import pwd

    from pytest_postgresql.executors import PostgreSQLExecutor

    base = Path(tempfile.mkdtemp(prefix="phasecat-pg-"))
    executable = pg_ctl
    if os.geteuid() == 0:
        pg_user = pwd.getpwnam("postgres")
        os.chown(base, pg_user.pw_uid, pg_user.pw_gid)
        wrapper = Path(tempfile.mkdtemp(prefix="phasecat-pgbin-")) / "pg_ctl"
        wrapper.write_text(f'#!/bin/sh\nexec runuser -u postgres -- "{pg_ctl}" "$@"\n')
        wrapper.chmod(stat.S_IRWXU | stat.S_IRGRP | stat.S_IXGRP | stat.S_IROTH | stat.S_IXOTH)
        executable = str(wrapper)
    port = free_port()
    executor = PostgreSQLExecutor(
        executable=executable,
        host="127.0.0.1",
        port=port,
        datadir=str(base / "data"),
        unixsocketdir=str(base),
        logfile=str(base / "postgresql.log"),
        startparams="-w",
        dbname="phasecat",
        user="postgres",
        # A throw-away server: durability is not what the tests measure.
        postgres_options="-c fsync=off -c synchronous_commit=off -c full_page_writes=off -c max_connections=200",
    )
    executor.start()
    try:
        _wait_until_ready("127.0.0.1", port)
        yield ("127.0.0.1", port)
    finally:
        executor.stop()
        shutil.rmtree(base, ignore_errors=True)
        if executable != pg_ctl:
            shutil.rmtree(Path(executable).parent, ignore_errors=True)


def _wait_until_ready(host: str, port: int, timeout_s: float = 60.0) -> None:
    """The port opens before the server accepts sessions ("the database system is starting up")."""
    import psycopg

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with psycopg.connect(host=host, port=port, user="postgres", dbname="postgres", connect_timeout=5):
                return
        except psycopg.OperationalError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def create_database(host: str, port: int, name: str) -> str:
    """Create an empty database; returns its URL."""
    import psycopg

    with psycopg.connect(host=host, port=port, user="postgres", dbname="postgres", autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    return f"postgresql://postgres@{host}:{port}/{name}"
