"""SQL engines for every service database (the job tables, the catalogue).

* :func:`normalise_url`: ``postgresql://`` and ``postgres://`` mean the psycopg 3 driver we ship;
* SQLite files get WAL, ``busy_timeout`` and ``synchronous=NORMAL`` on every connection, so the agent,
  the worker processes and ``status`` read and write one file at once; their folder is created;
* PostgreSQL connections get ``connect_timeout``, TCP keepalives and server-side ``statement_timeout`` and
  ``lock_timeout`` (the ``database`` section of the settings, :func:`timeouts`): a silent server fails a
  call within its bound instead of hanging it (docs/reliability.md, "Timeouts");
* :func:`get_engine`: one engine per URL and process; :func:`dispose_after_fork` drops the pooled
  connections a forked worker process inherited (a connection must never be shared across a fork).
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.pool import StaticPool

_engines: dict[str, Engine] = {}
_lock = threading.Lock()


def timeouts() -> Any:
    """The ``database`` section of this process's settings (its timeouts), or the defaults when the
    settings cannot be built here (their error is reported where they are read)."""
    from .config import DatabaseSection, SettingsError, get_settings

    try:
        return get_settings().database
    except SettingsError:
        return DatabaseSection()


def postgres_connect_args(section: Any) -> dict[str, Any]:
    """libpq options of every PostgreSQL connection: bounded connect, keepalives, server-side timeouts."""
    options = []
    if section.statement_timeout_s:
        options.append(f"-c statement_timeout={int(section.statement_timeout_s * 1000)}")
    if section.lock_timeout_s:
        options.append(f"-c lock_timeout={int(section.lock_timeout_s * 1000)}")
    args: dict[str, Any] = {"connect_timeout": int(section.connect_timeout_s), "keepalives": 1,
                            "keepalives_idle": 30, "keepalives_interval": 10, "keepalives_count": 3}
    if options:
        args["options"] = " ".join(options)
    return args


def normalise_url(url: str) -> str:
    """``postgresql://`` and ``postgres://`` mean psycopg 3 here (the driver we ship)."""
    for prefix in ("postgresql://", "postgres://"):
        if url.startswith(prefix):
            return "postgresql+psycopg://" + url[len(prefix) :]
    return url


def is_sqlite(url_or_engine: str | Engine) -> bool:
    url = url_or_engine.url if isinstance(url_or_engine, Engine) else make_url(normalise_url(url_or_engine))
    return url.get_backend_name() == "sqlite"


def sqlite_pragmas(dbapi_connection: Any, _record: Any, *, busy_timeout_s: float = 30.0) -> None:
    """Per-connection SQLite settings (WAL: readers run while one writer holds the lock)."""
    cur = dbapi_connection.cursor()
    cur.execute("PRAGMA journal_mode=WAL")
    cur.execute("PRAGMA synchronous=NORMAL")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.execute(f"PRAGMA busy_timeout={int(busy_timeout_s * 1000)}")
    cur.close()


def create_sql_engine(url: str, *, pool_size: int = 10, max_overflow: int = 20) -> Engine:
    """A new engine for ``url`` (the folder of a SQLite file is created)."""
    url = normalise_url(url)
    parsed = make_url(url)
    section = timeouts()
    if parsed.get_backend_name() != "sqlite":
        connect_args = postgres_connect_args(section) if parsed.get_backend_name() == "postgresql" else {}
        return create_engine(url, pool_pre_ping=True, pool_size=pool_size, max_overflow=max_overflow,
                             pool_timeout=30, connect_args=connect_args)
    database = parsed.database
    busy = float(section.sqlite_busy_timeout_s)
    kwargs: dict[str, Any] = {"connect_args": {"check_same_thread": False, "timeout": busy}}
    if not database or database == ":memory:":
        kwargs["poolclass"] = StaticPool
    else:
        Path(database).expanduser().parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(url, **kwargs)
    event.listen(engine, "connect", lambda conn, record: sqlite_pragmas(conn, record, busy_timeout_s=busy))
    return engine


def get_engine(url: str) -> Engine:
    """The process-wide engine of ``url``."""
    key = normalise_url(url)
    with _lock:
        engine = _engines.get(key)
        if engine is None:
            engine = _engines[key] = create_sql_engine(key)
        return engine


def dispose_after_fork() -> None:
    """Forget the pooled connections inherited from the parent (call first in a forked process)."""
    with _lock:
        for engine in _engines.values():
            engine.dispose(close=False)


def dispose_all() -> None:
    """Close every engine of this process (tests, shutdown)."""
    with _lock:
        for engine in _engines.values():
            engine.dispose()
        _engines.clear()
