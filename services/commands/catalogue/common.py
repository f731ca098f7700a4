"""What every ``phasecat catalogue`` action shares: where its answers come from (a server with
``--url``, else the database itself, behind the one catalogue service interface), catalogue errors turned into the CLI's
one-line error, the ``--channel`` argument and the ``--json`` output."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, overload

from pydantic import BaseModel

from .._argtypes import CHANNELS

if TYPE_CHECKING:
    from phasecat.services.catalogue.service import CatalogueService


def open_backend(args: argparse.Namespace) -> CatalogueService:
    """An HTTP client (``--url``) or the database itself, behind the same interface
    (:class:`~phasecat.services.catalogue.service.CatalogueService`)."""
    # lazy: the settings (pydantic-settings) are read only when a command runs
    from phasecat.services.config import get_settings

    settings = get_settings()
    url = args.url or settings.catalogue.url
    if url:
        # lazy: the catalogue (SQLAlchemy, httpx, FastAPI: the [catalogue] extra), not needed for --help
        from phasecat.services.catalogue.client import CatalogueClient

        token = args.token
        if token is None and settings.catalogue.api_token is not None:
            token = settings.catalogue.api_token.get_secret_value()
        client = CatalogueClient(url, token=token)
        vars(args).setdefault("open_clients", []).append(client)  # closed by one_line_errors once the command ends
        return client
    return local_backend(args.database_url or settings.database.url, create=bool(vars(args).get("creates_database")))


def local_backend(database_url: str, *, create: bool = False) -> CatalogueService:
    """The catalogue database itself (``create``: a SQLite file that does not exist yet is created, else
    refused)."""
    # lazy: the catalogue (SQLAlchemy, httpx, FastAPI: the [catalogue] extra), not needed for --help
    from phasecat.services.catalogue.local import LocalCatalogue

    if not create:
        require_existing_sqlite(database_url)
    return LocalCatalogue(database_url)


#: Where the demo (``python -m phasecat.services.demo --out demo-output``) leaves its catalogue.
DEMO_DATABASE_URL = "sqlite:///demo-output/phasecat-data/catalogue.sqlite"


def require_existing_sqlite(database_url: str) -> None:
    """Refuse to read a SQLite catalogue that does not exist: opening it would create an empty one."""
    # lazy: SQLAlchemy (the [catalogue] and [pipeline] extras), not needed for --help
    from sqlalchemy.engine import make_url

    try:
        url = make_url(database_url)
    except Exception:  # noqa: BLE001 — the engine reports a bad URL itself
        return
    if url.get_backend_name() != "sqlite" or url.database in (None, "", ":memory:"):
        return
    if url.database.startswith("file:"):
        return
    path = Path(url.database)
    if not path.is_file():
        # lazy: the exit statuses (no dependency), only on this error
        from .._exit import ServiceUnavailable

        raise ServiceUnavailable(
            f"no catalogue database at {str(path.resolve())!r}; point the command at an existing one with "
            f"--database-url (the demo's: --database-url {DEMO_DATABASE_URL}, "
            "or PHASECAT_DATA_DIR=demo-output/phasecat-data) or at a server with --url"
        )


def answer(args: argparse.Namespace, obj: Any, text: Any) -> int:
    """Print ``obj`` as JSON with ``--json``, otherwise the line ``text()`` builds; exit status 0."""
    if args.json:
        print_model(obj, True)
    else:
        print(text())
    return 0


def print_model(obj: Any, as_json: bool) -> None:
    if as_json:
        if isinstance(obj, list):
            print(json.dumps([o.model_dump(mode="json") for o in obj], indent=1))
        elif isinstance(obj, BaseModel):
            print(obj.model_dump_json(indent=1))
        else:
            print(json.dumps(obj, indent=1))


def one_line_errors(func: Any) -> Any:
    """Turn catalogue and client errors into the CLI's one-line ValueError."""

    def run(args: argparse.Namespace) -> int:
        # lazy: the catalogue's errors (no dependency, but the catalogue package), not needed for --help
        from phasecat.services.catalogue.errors import (
            CatalogueClientError,
            CatalogueError,
            CatalogueUnavailable,
        )

        try:
            return int(func(args) or 0)
        except CatalogueUnavailable:
            raise  # a service that cannot be reached, not bad input: the CLI's own message and status
        except CatalogueError as exc:
            raise ValueError(exc.detail) from None
        except CatalogueClientError as exc:
            raise ValueError(str(exc)) from None
        finally:
            for client in vars(args).pop("open_clients", []):
                client.close()

    return run


@overload
def channel_arg(args: argparse.Namespace, *, required: Literal[True] = True) -> str: ...


@overload
def channel_arg(args: argparse.Namespace, *, required: bool) -> str | None: ...


def channel_arg(args: argparse.Namespace, *, required: bool = True) -> str | None:
    """The channel from ``--channel`` or the (older) positional form; both given must agree."""
    given = [c.upper() for c in (args.channel_option, vars(args).get("channel")) if c]
    for c in given:
        if c not in CHANNELS:
            raise ValueError(f"--channel must be one of R, G, B, got {c!r}")
    if len(set(given)) > 1:
        raise ValueError(f"two different channels given: {given[1]} and --channel {given[0]}")
    if not given and required:
        raise ValueError("which channel? pass --channel R, G or B")
    return given[0] if given else None
