"""The ``phasecat`` command line.

Each sub-command lives in its own module under :mod:`phasecat.services.commands` and
exposes ``register(subparsers)``; this file only assembles them, so the
science stays importable without the CLI.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from phasecat.services.commands._exit import BAD_INPUT, FAILED, INTERRUPTED, UNAVAILABLE, ServiceUnavailable

#: Sub-command modules, in the order ``phasecat --help`` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "phasecat.services.commands.synth",
    "phasecat.services.commands.agent",
    "phasecat.services.commands.worker",
    "phasecat.services.commands.status",
    "phasecat.services.commands.simulate",
    "phasecat.services.commands.devices",
    "phasecat.services.commands.extract",
    "phasecat.services.commands.calibrate",
    "phasecat.services.commands.chessboard",
    "phasecat.services.commands.catalogue",
    "phasecat.services.commands.render",
    "phasecat.services.commands.campaign",
    "phasecat.services.commands.reextract",
    "phasecat.services.commands.requeue",
    "phasecat.services.commands.lineage",
    "phasecat.services.commands.doctor",
    "phasecat.services.commands.plan",
)

#: The command each module registers (a test checks it against the modules): a command line that names
#: one imports only its module, not the other commands' (their imports are most of ``--help``'s time).
COMMAND_OF_MODULE: dict[str, str] = {
    "phasecat.services.commands.synth": "synth-frame",
    "phasecat.services.commands.agent": "capture-agent",
    "phasecat.services.commands.worker": "worker",
    "phasecat.services.commands.status": "status",
    "phasecat.services.commands.simulate": "simulate",
    "phasecat.services.commands.devices": "devices",
    "phasecat.services.commands.extract": "extract",
    "phasecat.services.commands.calibrate": "calibrate",
    "phasecat.services.commands.chessboard": "chessboard",
    "phasecat.services.commands.catalogue": "catalogue",
    "phasecat.services.commands.render": "render",
    "phasecat.services.commands.campaign": "campaign",
    "phasecat.services.commands.reextract": "reextract",
    "phasecat.services.commands.requeue": "requeue",
    "phasecat.services.commands.lineage": "lineage",
    "phasecat.services.commands.doctor": "doctor",
    "phasecat.services.commands.plan": "plan",
}


#: Optional dependencies → the extra that installs them (``pip install 'phasecat[EXTRA]'``).
EXTRA_OF_MODULE: dict[str, str] = {
    "celery": "pipeline", "kombu": "pipeline", "redis": "pipeline", "minio": "pipeline", "watchdog": "pipeline",
    "sqlalchemy": "pipeline,catalogue", "alembic": "pipeline,catalogue", "psycopg": "pipeline,catalogue",
    "prometheus_client": "pipeline,catalogue", "httpx": "catalogue", "fastapi": "catalogue",
    "uvicorn": "catalogue", "jinja2": "catalogue", "starlette": "catalogue", "mitsuba": "render",
    "drjit": "render",
}


def missing_extra_message(command: str, exc: ModuleNotFoundError) -> str | None:
    """One line naming the extra to install when a command needs an optional dependency; None otherwise."""
    top = (exc.name or "").split(".")[0]
    extra = EXTRA_OF_MODULE.get(top)
    if extra is None:
        return None
    return (f"phasecat {command}: error: this command needs the optional package {top!r}; "
            f"install it with: pip install 'phasecat[{extra}]'")


def _redacted(url: str | None) -> str:
    if not url:
        return "<not set>"
    try:
        from phasecat.services.urls import redact_url

        return redact_url(url)
    except Exception:  # noqa: BLE001 — a message must never fail, nor leak a password
        return url.split("@")[-1]


def _read_only(path: Path) -> bool:
    """Whether ``path`` (a folder or a file) cannot be written: a read-only mount (even for root), or no
    write permission."""
    try:
        return bool(os.statvfs(path).f_flag & os.ST_RDONLY) or not os.access(path, os.W_OK)
    except OSError:
        return False


def _data_dir() -> Path | None:
    try:
        from phasecat.services.config import get_settings

        return get_settings().paths.data_dir
    except Exception:  # noqa: BLE001 — a message must never fail
        return None


def _folder_of(path: Path) -> Path:
    """The folder to name for a file that cannot be written: the data folder when the file lies in it,
    else its nearest existing folder."""
    data = _data_dir()
    if data is not None and (path == data or data in path.parents) and _read_only(data):
        return data
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return folder


def read_only_message(command: str, args: argparse.Namespace, exc: BaseException) -> str | None:
    """One line for a file or a SQLite database on a read-only folder; None otherwise."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.filename and (
                e.errno == errno.EROFS or (e.errno in (errno.EACCES, errno.EPERM)
                                           and _read_only(_folder_of(Path(os.fsdecode(e.filename)))))):
            path = Path(os.fsdecode(e.filename))
            return (f"phasecat {command}: error: the folder {_folder_of(path)} is read-only (cannot write {path}); "
                    "make it writable, or point PHASECAT_DATA_DIR at a writable folder")
        e = e.__cause__ or e.__context__
    names = {f"{c.__module__}.{c.__qualname__}" for c in type(exc).__mro__}
    if "sqlalchemy.exc.OperationalError" not in names:
        return None
    from sqlalchemy.engine import make_url

    try:
        url = make_url(vars(args).get("database_url") or _settings_database_url())
    except Exception:  # noqa: BLE001 — not a URL we can read: the generic message
        return None
    if url.get_backend_name() != "sqlite" or not url.database or url.database == ":memory:":
        return None
    db = Path(url.database).absolute()
    folder = db.parent if db.parent.exists() else _folder_of(db)
    if not (_read_only(folder) or (db.exists() and _read_only(db))):
        return None
    return (f"phasecat {command}: error: the database {db} cannot be opened for writing: the folder {folder} is "
            "read-only; make it writable, or work on a copy in a writable folder (PHASECAT_DATA_DIR, "
            "PHASECAT_DATABASE_URL)")


def _settings_database_url() -> str:
    from phasecat.services.config import get_settings

    return get_settings().database.url


def unreachable_message(command: str, args: argparse.Namespace, exc: BaseException) -> str | None:
    """One line for a service or device that cannot be reached (HTTP, database, Redis, OpenCL); None otherwise.

    Classified by the exception's type, so that no optional package is imported to recognise it; an error
    raised *from* one of these (Celery's "the result store cannot be reached" ``RuntimeError``) is
    classified by its cause.
    """
    cause = exc.__cause__
    if type(exc) is RuntimeError and cause is not None:
        exc = cause
    names = {f"{c.__module__}.{c.__qualname__}" for c in type(exc).__mro__}
    if "phasecat.services.catalogue.errors.CatalogueUnavailable" in names:
        return f"phasecat {command}: error: {exc}"
    if "httpx.TransportError" in names:
        request = vars(exc).get("_request")  # set by httpx when the request was built
        tried = str(request.url) if request is not None else (vars(args).get("url") or "the catalogue URL")
        return (f"phasecat {command}: error: cannot reach the catalogue server at {tried} "
                f"({type(exc).__name__}: {exc}); start it with 'phasecat catalogue serve' or fix "
                "--url / PHASECAT_CATALOGUE_URL")
    if "sqlalchemy.exc.OperationalError" in names or "sqlalchemy.exc.InterfaceError" in names:
        from phasecat.services.config import get_settings

        url = vars(args).get("database_url") or get_settings().database.url
        orig = vars(exc).get("orig") or exc  # the driver's own error
        reason = str(orig).strip().splitlines()[0] if str(orig).strip() else type(orig).__name__
        return (f"phasecat {command}: error: cannot open the database {_redacted(url)} ({reason}); "
                "start PostgreSQL (or the database it names) or point --database-url / PHASECAT_DATABASE_URL "
                "at a reachable one")
    if "phasecat.pipelines.photon.opencl.OpenCLDeviceError" in names:
        return f"phasecat {command}: error: {exc}; 'phasecat devices' lists what works here"
    if "phasecat.services.stores.base.StoreUnavailable" in names:
        from phasecat.services.config import get_settings

        return (f"phasecat {command}: error: cannot reach the object store {_redacted(get_settings().store.url)} "
                f"({exc}); start it (versitygw, MinIO, S3) or fix PHASECAT_STORE_URL")
    if "redis.exceptions.ConnectionError" in names or "kombu.exceptions.OperationalError" in names:
        from phasecat.services.config import get_settings

        return (f"phasecat {command}: error: cannot reach the broker {_redacted(get_settings().broker.url)} "
                f"({exc}); start redis-server or fix PHASECAT_BROKER_URL")
    return None


def _version() -> str:
    # lazy: importlib.metadata (~20 ms to import) only for --version
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("phasecat")
    except PackageNotFoundError:  # running from a source tree that is not installed
        return "unknown"


class _VersionAction(argparse.Action):
    """``--version``: the installed version, looked up only when asked (importlib.metadata is slow to load)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        parser.exit(message=f"phasecat {_version()}\n")


def command_named(argv: Sequence[str]) -> str | None:
    """The command ``argv`` runs when only ``-v`` flags come before its name, else None (the whole parser)."""
    for word in argv:
        if (word.startswith("-v") and set(word[1:]) == {"v"}) or word == "--verbose":
            continue
        return word if word in COMMAND_OF_MODULE.values() else None
    return None


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``phasecat`` parser; ``only``: with that command alone (its help and errors are the same)."""
    parser = argparse.ArgumentParser(
        prog="phasecat",
        description="Measure non-parametric scattering phase functions of liquids from one image, "
        "and run the measurement as a pipeline (capture-agent, workers, catalogue).",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    parser.add_argument("--version", action=_VersionAction, help="show program's version number and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        if only is None or COMMAND_OF_MODULE[name] == only:
            importlib.import_module(name).register(sub)
    from phasecat.services.commands import _help

    _help.apply(parser)
    return parser


class _LineTracker:
    """stderr, remembering whether the last thing written ended a line (a progress bar does not)."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream
        self.at_line_start = True

    def write(self, text: str) -> int:
        if text:
            self.at_line_start = text.endswith("\n")
        return int(self._stream.write(text) or 0)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = command_named(argv)
    original = sys.stderr
    tracker = _LineTracker(original) if command != "worker" else None  # Celery takes over the worker's stderr
    if tracker is not None:
        sys.stderr = tracker
    try:
        return _main(argv)
    except KeyboardInterrupt:
        # Ctrl-C: one line, no traceback; what was written stays whole (outputs are renamed into place)
        _close_bars()
        # end the line a progress bar left open (a terminal also shows ^C there)
        end = "\n" if original.isatty() or (tracker is not None and not tracker.at_line_start) else ""
        print(f"{end}phasecat{' ' + command if command else ''}: interrupted", file=original)
        return INTERRUPTED
    finally:
        if tracker is not None and sys.stderr is tracker:
            sys.stderr = original


def _close_bars() -> None:
    """Close the progress bars an interrupt left open, so that the next line of stderr is a line of its own."""
    tqdm = sys.modules.get("tqdm")
    if tqdm is None:
        return
    for bar in list(tqdm.tqdm._instances):
        try:
            bar.close()
        except Exception:  # noqa: BLE001 — a bar interrupted while it was being built: its line is ended below
            print("", file=sys.stderr)


def command_line(args: argparse.Namespace) -> str:
    """The command as typed, down to its action: ``catalogue ls``, ``campaign run``, ``calibrate geometry``."""
    words = [args.command]
    for dest in ("catalogue_command", "medium_command", "campaign_command", "calibrate_command", "agent_command"):
        if isinstance(vars(args).get(dest), str):
            words.append(vars(args)[dest])
    return " ".join(words)


def _one_line(exc: BaseException) -> str:
    """The message of a refused input in one line: a pydantic ValidationError as ``field: message`` (the
    schemas' own wording), never its multi-line dump."""
    if any(c.__name__ == "ValidationError" and c.__module__.startswith("pydantic") for c in type(exc).__mro__):
        from phasecat.schemas.common import one_line

        return one_line(exc)  # type: ignore[arg-type]
    return " ".join(str(exc).split("\n"))


def _main(argv: list[str]) -> int:
    parser = build_parser(only=command_named(argv))
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    name = command_line(args)
    try:
        return int(args.func(args) or 0)
    except ServiceUnavailable as exc:
        print(f"phasecat {name}: error: {exc}", file=sys.stderr)
        return UNAVAILABLE
    except TimeoutError as exc:
        text = " ".join((str(exc) or "timed out").split("\n"))
        if "unfinished after" in text:
            # a wait that gave up (--timeout-s): the work did not finish
            print(f"phasecat {name}: error: {text}; wait longer with --timeout-s, or follow it with 'phasecat status'",
                  file=sys.stderr)
            return FAILED
        # a service that stayed silent past its bound (a read timeout, a wait's outage horizon): unavailable
        print(f"phasecat {name}: error: {text}", file=sys.stderr)
        return UNAVAILABLE
    except (ValueError, FileNotFoundError) as exc:
        # Bad input is the user's to fix: one readable line, no traceback.
        print(f"phasecat {name}: error: {_one_line(exc)}", file=sys.stderr)
        return BAD_INPUT
    except ModuleNotFoundError as exc:
        message = missing_extra_message(name, exc)
        if message is None:
            raise
        print(message, file=sys.stderr)
        return BAD_INPUT
    except Exception as exc:
        message = read_only_message(name, args, exc)
        if message is not None:
            print(message, file=sys.stderr)
            return BAD_INPUT
        message = unreachable_message(name, args, exc)
        if message is None:
            raise
        print(message, file=sys.stderr)
        return BAD_INPUT if "OpenCLDeviceError" in {c.__name__ for c in type(exc).__mro__} else UNAVAILABLE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
