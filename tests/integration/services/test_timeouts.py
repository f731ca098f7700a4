"""A peer that accepts a connection and never answers: every client of the pipeline fails within its bound.

A real TCP server on 127.0.0.1 (started here) accepts and then stays silent, as a hung Redis, S3 server,
PostgreSQL or catalogue server would.  Each client — Celery's producer on Redis, the S3 store, the
SQLAlchemy engine on PostgreSQL, the catalogue's HTTP client — must give up with its own error naming the
problem; the commands turn it into one line on stderr, exit 2.  pytest-timeout is the guard against a hang
(no wall-clock assert): with the bounds set here, each call ends in a few seconds.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from phasecat.services.config import PhasecatSettings
from phasecat.testing.servers import pipeline_env

pytestmark = pytest.mark.integration


class SilentServer:
    """Accepts every connection on 127.0.0.1 and never sends a byte (the connections are kept open)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(64)
        self.port = int(self.sock.getsockname()[1])
        self.accepted: list[socket.socket] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        self.sock.settimeout(0.2)
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            self.accepted.append(conn)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        for c in self.accepted:
            c.close()
        self.sock.close()


@pytest.fixture
def silent() -> Iterator[SilentServer]:
    server = SilentServer()
    yield server
    server.close()


def _settings(tmp_path: Path, **values: object) -> PhasecatSettings:
    return PhasecatSettings.from_environ({k: str(v) for k, v in {"PHASECAT_DATA_DIR": tmp_path / "data",
                                                                  **values}.items()})


@pytest.mark.timeout(90)
def test_a_silent_redis_fails_a_send_within_its_socket_timeout(tmp_path: Path, silent: SilentServer) -> None:
    from phasecat.services.worker.app import client_app

    url = f"redis://127.0.0.1:{silent.port}/0"
    settings = _settings(tmp_path, PHASECAT_BROKER_URL=url, PHASECAT_RESULT_BACKEND=url,
                         PHASECAT_BROKER_SOCKET_TIMEOUT_S=2, PHASECAT_BROKER_CONNECT_TIMEOUT_S=1)
    app = client_app(settings)
    with pytest.raises(Exception) as err:  # noqa: B017,PT011 - the chain is checked below
        app.send_task("phasecat.extract", args=[{}], queue="extract")
    chain: list[BaseException] = []
    e: BaseException | None = err.value
    while e is not None:
        chain.append(e)
        e = e.__cause__ or e.__context__
    assert any("Timeout" in type(x).__name__ or "timeout" in str(x).lower() for x in chain), chain
    assert silent.accepted, "the client never reached the silent server"


@pytest.mark.timeout(60)
def test_a_silent_s3_server_is_store_unavailable_within_its_bound(tmp_path: Path, silent: SilentServer) -> None:
    from phasecat.services.stores import StoreUnavailable, open_store

    settings = _settings(tmp_path, PHASECAT_STORE_URL=f"s3://ak:sk@127.0.0.1:{silent.port}/bucket?secure=false",
                         PHASECAT_STORE_TIMEOUT_S=1, PHASECAT_STORE_RETRIES=1)
    store = open_store(settings)
    with pytest.raises(StoreUnavailable) as err:
        store.exists("results/extraction/x.json")
    text = str(err.value)
    assert "unreachable" in text and "Timeout" in text and "\n" not in text, text
    assert "sk" not in text.split("unreachable")[0].replace("s3://", ""), text  # never the secret


@pytest.mark.timeout(60)
def test_a_silent_postgresql_fails_the_connect_within_connect_timeout(silent: SilentServer,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    from sqlalchemy import text
    from sqlalchemy.exc import OperationalError

    from phasecat.services.config import get_settings
    from phasecat.services.sql import create_sql_engine

    monkeypatch.setenv("PHASECAT_DATABASE_CONNECT_TIMEOUT_S", "2")
    get_settings.cache_clear()
    try:
        engine = create_sql_engine(f"postgresql://u:pw@127.0.0.1:{silent.port}/db")
    finally:
        get_settings.cache_clear()
    with pytest.raises(OperationalError) as err:
        with engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    engine.dispose()
    assert "timeout" in str(err.value.orig).lower(), err.value.orig
    assert silent.accepted, "the client never reached the silent server"


def _cli(env: dict[str, str], *argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "phasecat.services.cli", *argv], env=env, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.timeout(120)
def test_commands_on_a_silent_database_or_catalogue_end_in_one_line(tmp_path: Path, silent: SilentServer) -> None:
    env = pipeline_env(data_dir=tmp_path / "data", extra={
        "PHASECAT_DATABASE_URL": f"postgresql://u:pw@127.0.0.1:{silent.port}/db",
        "PHASECAT_DATABASE_CONNECT_TIMEOUT_S": "2", "PHASECAT_HTTP_CONNECT_TIMEOUT_S": "1",
        "PHASECAT_HTTP_READ_TIMEOUT_S": "2"})
    status = _cli(env, "status")
    lines = status.stderr.strip().splitlines()
    assert status.returncode == 4 and len(lines) == 1 and "Traceback" not in status.stderr, status.stderr
    assert "cannot open the database" in lines[0] and "timeout" in lines[0].lower() and "pw" not in lines[0], lines

    ls = _cli(env, "catalogue", "ls", "--url", f"http://127.0.0.1:{silent.port}")
    lines = ls.stderr.strip().splitlines()
    assert ls.returncode == 4 and len(lines) == 1 and "Traceback" not in ls.stderr, ls.stderr
    assert "no answer" in lines[0] and "timed out" in lines[0] and "catalogue serve" in lines[0], lines


def test_the_result_stores_give_up_is_reported_as_the_broker(monkeypatch: pytest.MonkeyPatch) -> None:
    """Celery raises ``RuntimeError`` from the redis error once its result subscription gives up; the
    command's one line names the broker, not a traceback."""
    import argparse

    from kombu.exceptions import OperationalError

    from phasecat.services.cli import unreachable_message
    from phasecat.services.config import get_settings

    monkeypatch.setenv("PHASECAT_BROKER_URL", "redis://:secretpassword@127.0.0.1:1/0")
    get_settings.cache_clear()
    try:
        try:
            raise RuntimeError("Retry limit exceeded") from OperationalError("Timeout reading from socket")
        except RuntimeError as exc:
            line = unreachable_message("requeue", argparse.Namespace(), exc)
    finally:
        get_settings.cache_clear()
    assert line is not None and "cannot reach the broker" in line and "Timeout reading from socket" in line, line
    assert "secretpassword" not in line, line
