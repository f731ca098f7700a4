"""Fixtures of the catalogue tests (every tier): SQLite files, a real PostgreSQL server, a live HTTP server.

PostgreSQL comes from Debian's binaries (``/usr/lib/postgresql/<v>/bin``) and is
started by pytest-postgresql's executor (``phasecat.testing.catalogue.postgres_server``).
PostgreSQL refuses to run as root (CI runs as root), so under root every ``pg_ctl`` call goes through a small
wrapper that runs it as the unprivileged ``postgres`` user, in a data
directory that user owns.
"""

from __future__ import annotations

import os
import pwd
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from phasecat.testing.catalogue import PG_BIN_GLOB, create_database, pg_ctl_path, postgres_server
from tests.support.prereq import require


def _dispose_engines() -> None:
    # SQLAlchemy and Alembic load with the catalogue's database module: only where a test uses a database
    from phasecat.services.catalogue import db as catalogue_db

    catalogue_db.dispose_engines()


# ---------------------------------------------------------------- PostgreSQL


@pytest.fixture(scope="session")
def pg_server() -> Iterator[tuple[str, int]]:
    """A PostgreSQL server for the session: (host, port), superuser ``postgres``, trust auth on loopback."""
    require(pg_ctl_path() is not None, f"PostgreSQL server binaries not found ({PG_BIN_GLOB}/pg_ctl; apt-get install postgresql)")
    if os.geteuid() == 0:
        try:
            pwd.getpwnam("postgres")
            has_user = True
        except KeyError:
            has_user = False
        require(has_user and shutil.which("runuser") is not None,
                "running as root needs the 'postgres' user and runuser to start PostgreSQL unprivileged")
    with postgres_server() as server:
        yield server


@pytest.fixture
def pg_url(pg_server: tuple[str, int]) -> Iterator[str]:
    """A fresh, empty database on the session's server."""
    import psycopg

    host, port = pg_server
    name = "t_" + uuid.uuid4().hex[:12]
    yield create_database(host, port, name)
    _dispose_engines()
    with psycopg.connect(host=host, port=port, user="postgres", dbname="postgres", autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture
def sqlite_url(tmp_path: Path) -> Iterator[str]:
    yield f"sqlite:///{tmp_path / 'catalogue.sqlite'}"
    _dispose_engines()


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.integration)])
def db_url(request: pytest.FixtureRequest) -> str:
    """An empty catalogue database, once per backend."""
    return str(request.getfixturevalue("sqlite_url" if request.param == "sqlite" else "pg_url"))


