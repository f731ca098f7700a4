"""``phasecat catalogue serve`` (the HTTP service) and ``snapshot`` (the catalogue as static pages)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from .._output import check_output_path
from .common import one_line_errors, require_existing_sqlite


def run_serve(args: argparse.Namespace) -> int:
    # lazy: the catalogue (SQLAlchemy, httpx, FastAPI: the [catalogue] extra), not needed for --help
    from phasecat.services.catalogue.api import create_app, serve
    from phasecat.services.catalogue.environment import load_settings

    overrides: dict[str, Any] = {}
    if args.database_url:
        overrides["database_url"] = args.database_url
    settings = load_settings(**overrides)
    app = create_app(settings)
    print(
        f"phasecat catalogue: serving http://{args.host}:{args.port}/ (database {_redact(settings.database_url)})",
        file=sys.stderr,
    )
    serve(app, host=args.host, port=args.port, log_level=args.log_level)
    return 0


def _redact(url: str) -> str:
    """The database URL without its password."""
    # lazy: SQLAlchemy (the [catalogue] and [pipeline] extras), not needed for --help
    from sqlalchemy.engine import make_url

    try:
        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # noqa: BLE001 — never let a bad URL leak through an error message
        return "<unparsable URL>"


@one_line_errors
def run_snapshot(args: argparse.Namespace) -> int:
    # lazy: the catalogue (SQLAlchemy, httpx, FastAPI: the [catalogue] extra), not needed for --help
    from phasecat.services.catalogue.snapshot import write_static_snapshot
    from phasecat.services.config import get_settings

    if args.url:
        raise ValueError("snapshot reads the database itself: pass --database-url (not --url)")
    url = args.database_url or get_settings().database.url
    require_existing_sqlite(url)
    check_output_path(args.out, option="--out", directory=True)
    index = write_static_snapshot(url, args.out)
    print(f"wrote {index} (open it in a browser, or serve {args.out} with any static file server)")
    return 0
