"""Fixtures of the catalogue tests: SQLite files, a real PostgreSQL server, a live HTTP server.

PostgreSQL comes from Debian's binaries (``/usr/lib/postgresql/<v>/bin``) and is
started by pytest-postgresql's executor.  PostgreSQL refuses to run as root
(CI runs as root), so under root every ``pg_ctl`` call goes through a small
wrapper that runs it as the unprivileged ``postgres`` user, in a data
directory that user owns.
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import stat
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from services.catalogue import db as catalogue_db
from tests.catalogue.helpers import free_port
from tests.conftest import require

PG_BIN_GLOB = "/usr/lib/postgresql/*/bin"


# ---------------------------------------------------------------- PostgreSQL


def _pg_ctl() -> str | None:
    found = sorted(glob.glob(f"{PG_BIN_GLOB}/pg_ctl"))
    return found[-1] if found else None


@pytest.fixture(scope="session")
def pg_server() -> Iterator[tuple[str, int]]:
    """A PostgreSQL server for the session: (host, port), superuser ``postgres``, trust auth on loopback."""
    pg_ctl = _pg_ctl()
    require(pg_ctl is not None, f"PostgreSQL server binaries not found ({PG_BIN_GLOB}/pg_ctl; apt-get install postgresql)")
    assert pg_ctl is not None
    from pytest_postgresql.executors import PostgreSQLExecutor

    base = Path(tempfile.mkdtemp(prefix="phasecat-pg-"))
    executable = pg_ctl
    if os.geteuid() == 0:
        try:
            pg_user = pwd.getpwnam("postgres")
        except KeyError:
            pg_user = None
        require(pg_user is not None and shutil.which("runuser") is not None,
                "running as root needs the 'postgres' user and runuser to start PostgreSQL unprivileged")
        assert pg_user is not None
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
        # A throw-away server: durability is not what these tests measure.
        postgres_options="-c fsync=off -c synchronous_commit=off -c full_page_writes=off -c max_connections=200",
    )
    executor.start()
    try:
        yield ("127.0.0.1", port)
    finally:
        executor.stop()
        shutil.rmtree(base, ignore_errors=True)
        if executable != pg_ctl:
            shutil.rmtree(Path(executable).parent, ignore_errors=True)


@pytest.fixture
def pg_url(pg_server: tuple[str, int]) -> Iterator[str]:
    """A fresh, empty database on the session's server."""
    import psycopg

    host, port = pg_server
    name = "t_" + uuid.uuid4().hex[:12]
    with psycopg.connect(host=host, port=port, user="postgres", dbname="postgres", autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    url = f"postgresql://postgres@{host}:{port}/{name}"
    yield url
    catalogue_db.dispose_engines()
    with psycopg.connect(host=host, port=port, user="postgres", dbname="postgres", autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture
def sqlite_url(tmp_path: Path) -> Iterator[str]:
    yield f"sqlite:///{tmp_path / 'catalogue.sqlite'}"
    catalogue_db.dispose_engines()


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest) -> str:
    """An empty catalogue database, once per backend."""
    return str(request.getfixturevalue("sqlite_url" if request.param == "sqlite" else "pg_url"))


