"""What every ``phasecat catalogue`` action shares: where its answers come from (a server with
``--url``, else the database itself, behind the same methods), catalogue errors turned into the CLI's
one-line error, the ``--channel`` argument and the ``--json`` output."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from .._argtypes import CHANNELS


def open_backend(args: argparse.Namespace) -> Any:
    """An HTTP client (``--url``) or the database itself, behind the same methods."""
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
    return LocalBackend(args.database_url or settings.database.url, create=bool(vars(args).get("creates_database")))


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
        raise ValueError(
            f"no catalogue database at {str(path.resolve())!r}; point the command at an existing one with "
            f"--database-url (the demo's: --database-url {DEMO_DATABASE_URL}, "
            "or PHASECAT_DATA_DIR=demo-output/phasecat-data) or at a server with --url"
        )


class LocalBackend:
    """The client's methods, answered from the database directly."""

    def __init__(self, database_url: str, *, create: bool = False) -> None:
        # lazy: the catalogue (SQLAlchemy, httpx, FastAPI: the [catalogue] extra), not needed for --help
        from phasecat.services.catalogue.repository import Catalogue

        if not create:
            require_existing_sqlite(database_url)
        self.cat = Catalogue.from_url(database_url)

    def list_media(self, **kw: Any) -> list[Any]:
        out, cursor = [], None
        while True:
            page = self.cat.list_media(cursor=cursor, limit=200, **kw)
            out += page.items
            cursor = page.next_cursor
            if cursor is None:
                return out

    def get_phase_function(self, slug: str, channel: str, *, version: str = "latest") -> Any:
        # lazy: the schemas (pydantic models): slow to import, not needed for --help
        from phasecat.schemas import Channel

        return self.cat.get_version(slug, Channel(channel), version)

    def get_all_channels(self, slug: str, *, version: str = "latest") -> Any:
        return self.cat.get_all_channels(slug, version)

    def history(self, slug: str, channel: str) -> list[Any]:
        # lazy: the schemas (pydantic models): slow to import, not needed for --help
        from phasecat.schemas import Channel

        out, cursor = [], None
        while True:
            page = self.cat.list_versions(slug, Channel(channel), cursor=cursor, limit=200)
            out += page.items
            cursor = page.next_cursor
            if cursor is None:
                return out

    def diff(self, slug: str, channel: str, a: str, b: str) -> Any:
        # lazy: the schemas (pydantic models): slow to import, not needed for --help
        from phasecat.schemas import Channel

        return self.cat.diff(slug, Channel(channel), a, b)

    def export(
        self, slug: str, channel: str, fmt: str, *, version: str = "latest", n: int | None = None
    ) -> bytes:
        # lazy: the catalogue (SQLAlchemy, httpx, FastAPI: the [catalogue] extra), not needed for --help
        from phasecat.services.catalogue import exports

        return exports.render(self.get_phase_function(slug, channel, version=version), fmt, n=n)

    def publish(
        self,
        slug: str,
        body: Any,
        *,
        status: str = "published",
        medium_name: str | None = None,
        force: bool = False,
    ) -> list[Any]:
        # lazy: the schemas (pydantic models): slow to import, not needed for --help
        from phasecat.schemas.catalogue import VersionStatus
        from phasecat.services.catalogue.publish import publish_body

        return publish_body(self.cat, slug, body, status=VersionStatus(status), force=force, medium_name=medium_name)

    def get_medium(self, slug: str) -> Any:
        return self.cat.get_medium(slug)

    def put_medium(self, slug: str, medium: Any) -> Any:
        return self.cat.upsert_medium(slug, medium)[0]

    def retract(self, slug: str, channel: str, version: int, reason: str) -> Any:
        # lazy: the schemas (pydantic models): slow to import, not needed for --help
        from phasecat.schemas import Channel

        return self.cat.retract(slug, Channel(channel), version, reason)

    def move_alias(self, slug: str, channel: str, name: str, version: int) -> Any:
        # lazy: the schemas (pydantic models): slow to import, not needed for --help
        from phasecat.schemas import Channel

        return self.cat.move_alias(slug, Channel(channel), name, version, if_match=None)

    def close(self) -> None:
        pass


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
        # lazy: the catalogue (SQLAlchemy, httpx, FastAPI: the [catalogue] extra), not needed for --help
        from phasecat.services.catalogue.client import CatalogueClientError
        from phasecat.services.catalogue.repository import CatalogueError

        try:
            return int(func(args) or 0)
        except CatalogueError as exc:
            raise ValueError(exc.detail) from None
        except CatalogueClientError as exc:
            raise ValueError(str(exc)) from None
        finally:
            for client in vars(args).pop("open_clients", []):
                client.close()

    return run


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
