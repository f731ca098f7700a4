"""Engines, sessions and schema migrations of the catalogue database."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sqlalchemy import Engine, insert, select, text, update
from sqlalchemy.exc import OperationalError, ProgrammingError
from sqlalchemy.orm import Session, sessionmaker

from .. import sql
from ..sql import create_sql_engine, is_sqlite, normalise_url
from .models import RevisionRow

if TYPE_CHECKING:
    from alembic.config import Config

__all__ = ["create_catalogue_engine", "get_engine", "is_sqlite", "normalise_url"]

MIGRATIONS_DIR = Path(__file__).with_name("migrations")
VERSION_TABLE = "catalogue_alembic_version"
#: The newest migration under ``migrations/versions`` (a test checks it against Alembic's head): a database
#: already there opens with one query, without loading Alembic.
HEAD_REVISION = "0003"

_migrated: set[str] = set()
_lock = threading.Lock()


def create_catalogue_engine(url: str) -> Engine:
    """A new engine for ``url`` (SQLite file directories are created); see :mod:`phasecat.services.sql`."""
    return create_sql_engine(url)


def get_engine(url: str) -> Engine:
    """The process-wide engine of ``url``, shared with the job tables (publishers in workers reuse it)."""
    return sql.get_engine(url)


def dispose_engines() -> None:
    with _lock:
        sql.dispose_all()
        _migrated.clear()


def alembic_config(url: str) -> Config:
    # lazy: Alembic (~0.15 s to import) only when a database is migrated, not when it is current
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    # ConfigParser interpolation would eat '%' in passwords.
    cfg.set_main_option("sqlalchemy.url", normalise_url(url).replace("%", "%%"))
    cfg.attributes["version_table"] = VERSION_TABLE
    return cfg


def upgrade(url: str, revision: str = "head", *, engine: Engine | None = None) -> None:
    """Migrate the catalogue tables of ``url`` to ``revision`` (from empty, too)."""
    # lazy: Alembic (~0.15 s to import) only when a database is migrated, not when it is current
    from alembic import command

    cfg = alembic_config(url)
    if engine is not None:
        with engine.begin() as conn:
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, revision)
    else:
        command.upgrade(cfg, revision)


def schema_revisions(engine: Engine) -> list[str]:
    """The migrations the database records as applied (Alembic's version table; none before the first)."""
    try:
        with engine.connect() as conn:
            return [str(r) for r in conn.execute(text(f"SELECT version_num FROM {VERSION_TABLE}")).scalars()]
    except (OperationalError, ProgrammingError):  # no version table yet: a new database
        return []


def ensure_migrated(url: str) -> Engine:
    """Engine for ``url`` with the schema at head, migrating once per process.

    A database already at :data:`HEAD_REVISION` costs one query; any other (new, older, a branch) is handed
    to Alembic's ``upgrade``, which also refuses one newer than this code knows.
    """
    engine = get_engine(url)
    key = normalise_url(url)
    if key not in _migrated:
        if schema_revisions(engine) != [HEAD_REVISION]:
            upgrade(key, engine=engine)
        _migrated.add(key)
    return engine


def include_object(obj: Any, name: str | None, type_: str, reflected: bool, compare_to: Any) -> bool:
    """Alembic filter: only the catalogue's own tables (never the job tracker's ``pipeline_*``)."""
    if type_ == "table" and name is not None:
        return not name.startswith("pipeline_") and name != VERSION_TABLE
    table = getattr(obj, "table", None)
    if table is not None and str(table.name).startswith("pipeline_"):
        return False
    return True


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


REVISION_QUERY = select(RevisionRow.revision).where(RevisionRow.id == 1)


def read_revision(engine: Engine) -> int:
    """The catalogue's revision: one primary-key lookup (-1 before the first write)."""
    with engine.connect() as conn:
        value = conn.execute(REVISION_QUERY).scalar()
    return -1 if value is None else int(value)


def bump_revision(session: Session) -> None:
    """Increment the catalogue's revision inside the caller's transaction (readers' cache key)."""
    done = session.execute(
        update(RevisionRow).where(RevisionRow.id == 1).values(revision=RevisionRow.revision + 1)
    )
    if not done.rowcount:  # type: ignore[attr-defined]
        session.execute(insert(RevisionRow).values(id=1, revision=1))


@contextmanager
def write_transaction(factory: sessionmaker[Session]) -> Iterator[Session]:
    """A session whose transaction takes the write lock up front on SQLite.

    SQLite's deferred transactions deadlock when two readers both try to
    upgrade to writers; ``BEGIN IMMEDIATE`` makes the second one wait
    (busy_timeout) instead.  PostgreSQL needs nothing here: the publisher
    locks the medium row (``SELECT … FOR UPDATE``).
    """
    with factory() as session:
        if session.get_bind().dialect.name == "sqlite":
            session.connection().exec_driver_sql("BEGIN IMMEDIATE")
        try:
            yield session
            bump_revision(session)
            session.commit()
        except BaseException:
            session.rollback()
            raise
