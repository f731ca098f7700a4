"""``phasecat catalogue serve|ls|get|history|diff|export|publish``.

``serve`` runs the HTTP service.  The other commands talk to a server when
``--url`` (or ``PHASECAT_CATALOGUE_URL``) is given, and otherwise open the
database of ``--database-url`` / ``PHASECAT_DATABASE_URL`` directly
(embedded mode: no server needed).  Writes to a server need a token with the
write scope in ``--token`` or ``PHASECAT_API_TOKEN``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from pydantic import BaseModel, TypeAdapter, ValidationError

from ._argtypes import CHANNELS
from ._argtypes import coefficients as coefficients_type
from ._output import check_output_path, write_output


def _backend(args: argparse.Namespace) -> Any:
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
        vars(args).setdefault("open_clients", []).append(client)  # closed by _catch once the command ends
        return client
    return _Local(args.database_url or settings.database.url, create=bool(vars(args).get("creates_database")))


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


class _Local:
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


def _answer(args: argparse.Namespace, obj: Any, text: Any) -> int:
    """Print ``obj`` as JSON with ``--json``, otherwise the line ``text()`` builds; exit status 0."""
    if args.json:
        _print(obj, True)
    else:
        print(text())
    return 0


def _print(obj: Any, as_json: bool) -> None:
    if as_json:
        if isinstance(obj, list):
            print(json.dumps([o.model_dump(mode="json") for o in obj], indent=1))
        elif isinstance(obj, BaseModel):
            print(obj.model_dump_json(indent=1))
        else:
            print(json.dumps(obj, indent=1))


def _catch(func: Any) -> Any:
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


# ---------------------------------------------------------------- commands


def _channel(args: argparse.Namespace, *, required: bool = True) -> str | None:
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


def _serve(args: argparse.Namespace) -> int:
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


@_catch
def _ls(args: argparse.Namespace) -> int:
    b = _backend(args)
    media = b.list_media(q=args.q, tag=args.tag, campaign=args.campaign, rig=args.rig)
    if args.json:
        _print(media, True)
        return 0
    if not media:
        asked = " ".join(f"--{k} {v!r}" for k in ("q", "tag", "campaign", "rig") if (v := getattr(args, k)))
        print(f"no match{' for ' + asked if asked else ': the catalogue holds no media yet'}")
        return 0
    for m in media:
        chans = " ".join(
            f"{c.channel.value}:{c.versions}"
            + (f"(latest v{c.aliases['latest']})" if "latest" in c.aliases else "")
            for c in m.channels
        )
        print(f"{m.slug:<28} {m.name:<30} {','.join(m.tags):<20} {chans}")
    return 0


@_catch
def _get(args: argparse.Namespace) -> int:
    channel = _channel(args, required=False)
    b = _backend(args)
    if channel:
        v = b.get_phase_function(args.slug, channel, version=args.version)
        versions = [v]
    else:
        versions = b.get_all_channels(args.slug, version=args.version).channels
    if args.json:
        _print(versions[0] if channel else versions, True)
        return 0
    for v in versions:
        rng = f"{v.theta_measured[0]:.4f}–{v.theta_measured[1]:.4f} rad" if v.theta_measured else "—"
        print(
            f"{v.medium} {v.channel.value} v{v.version} [{v.status.value}] g={v.g:.4f} points={v.n_points} "
            f"measured {rng} aliases={','.join(v.aliases) or '-'} sha256={v.content_sha256[:12]}"
        )
    return 0


@_catch
def _history(args: argparse.Namespace) -> int:
    items = _backend(args).history(args.slug, _channel(args))
    if args.json:
        _print(items, True)
        return 0
    # lazy: the catalogue (SQLAlchemy, httpx, FastAPI: the [catalogue] extra), not needed for --help
    from phasecat.services.catalogue.client import summary_line

    if not items:
        print(f"{args.slug}: no versions of this channel yet")
    for v in items:
        print(summary_line(v))
    return 0


@_catch
def _diff(args: argparse.Namespace) -> int:
    refs = list(args.refs)
    if refs and refs[0].upper() in CHANNELS:  # the older positional form: SLUG CHANNEL A [B]
        args.channel = refs.pop(0)
    if not 1 <= len(refs) <= 2:
        raise ValueError("diff needs one or two versions: FROM [TO] (N or an alias; TO defaults to latest)")
    a, b = refs[0], (refs[1] if len(refs) == 2 else "latest")
    d = _backend(args).diff(args.slug, _channel(args), a, b)
    if args.json:
        _print(d, True)
        return 0
    z = "n/a" if d.max_abs_z is None else f"{d.max_abs_z:.2f}"
    print(
        f"{d.medium} {d.channel.value}: v{d.from_version} → v{d.to_version}: g {d.g_from:.4f} → {d.g_to:.4f}, "
        f"rms relative difference {d.rms_relative_difference:.3%} over angles measured in both, max |z| {z}"
    )
    return 0


@_catch
def _export(args: argparse.Namespace) -> int:
    channel = _channel(args)
    if args.output not in (None, "-"):
        check_output_path(args.output)
    data = _backend(args).export(args.slug, channel, args.format, version=args.version, n=args.n)
    if args.output in (None, "-"):
        sys.stdout.buffer.write(data)
    else:
        write_output(args.output, data)
        print(f"wrote {args.output} ({len(data)} bytes)", file=sys.stderr)
    return 0


@_catch
def _publish(args: argparse.Namespace) -> int:
    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas import ExtractionResult
    from phasecat.schemas.catalogue import PublishRequest

    text = Path(args.file).read_text(encoding="utf-8")
    adapter: TypeAdapter[ExtractionResult | PublishRequest] = TypeAdapter(ExtractionResult | PublishRequest)
    try:
        body = adapter.validate_json(text)
    except ValidationError as exc:
        raise ValueError(
            f"{args.file}: not an ExtractionResult or PublishRequest: {exc.errors()[0]['msg']}"
        ) from None
    slug = args.medium or (body.medium if isinstance(body, ExtractionResult) else None)
    if not slug:
        raise ValueError(f"{args.file} names no medium: pass --medium SLUG")
    flags = body.quality_flags if isinstance(body, ExtractionResult) else body.quality_flags
    errors = [f for f in flags if f.severity == "error"]
    if errors and args.status == "published" and not args.force:
        listed = "; ".join(
            f"{f.code}" + (f"[{f.channel.value}]" if f.channel else "") + f": {f.message}" for f in errors
        )
        raise ValueError(
            f"{args.file} carries error-severity quality flags ({listed}); not published. "
            "Publish it anyway with --force, or as a draft with --status draft"
        )
    b = _backend(args)
    if isinstance(b, _Local):
        items = b.publish(slug, body, status=args.status, medium_name=args.name, force=args.force)
    else:
        if args.name:
            _ensure_medium_named(b, slug, args.name)
        items = b.publish(slug, body, status=args.status, force=args.force)
    if isinstance(body, ExtractionResult) and body.coefficients:
        _adopt_coefficients(b, slug, body.coefficients)
    if args.json:
        _print(items, True)
        return 0
    for v in items:
        print(
            f"{v.medium} {v.channel.value} v{v.version} [{v.status.value}] "
            f"{'created' if v.created else 'already present'} sha256={v.content_sha256[:12]}"
        )
    return 0


def _medium_create(m: Any, **update: Any) -> Any:
    """A MediumCreate holding ``m``'s descriptive fields, with ``update`` applied."""
    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas.catalogue import MediumCreate

    fields = {"name": m.name, "description": m.description, "tags": list(m.tags), "coefficients": dict(m.coefficients),
              "conditions": m.conditions}
    fields.update({k: v for k, v in update.items() if v is not None})
    return MediumCreate(**fields)


def _adopt_coefficients(backend: Any, slug: str, coefficients: Any) -> None:
    """A medium with no coefficients yet takes the ones its first extraction used (never overwrites)."""
    m = backend.get_medium(slug)
    if not m.coefficients:
        backend.put_medium(slug, _medium_create(m, coefficients=dict(coefficients)))


def _ensure_medium_named(client: Any, slug: str, name: str) -> None:
    """``--name`` through a server: create the medium with that name when it does not exist yet."""
    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas.catalogue import MediumCreate
    from phasecat.services.catalogue.client import CatalogueClientError

    try:
        client.get_medium(slug)
    except CatalogueClientError as exc:
        if exc.status != 404:
            raise
        client.put_medium(slug, MediumCreate(name=name))


def _parse_tags(text: str | None) -> list[str] | None:
    return None if text is None else [t.strip() for t in text.split(",") if t.strip()]


def _parse_conditions(args: argparse.Namespace, current: Any) -> Any:
    """The medium's conditions after ``--conditions-file`` then ``--conditions KEY=VALUE …`` update the
    current ones (``KEY=`` removes a field); None when neither option is given."""
    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas import MeasurementConditions

    if args.conditions is None and args.conditions_file is None:
        return None
    data: dict[str, Any] = current.conditions.model_dump(exclude_none=True) if current and current.conditions else {}
    if args.conditions_file is not None:
        try:
            loaded = json.loads(Path(args.conditions_file).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"--conditions-file {args.conditions_file}: {exc}") from None
        if not isinstance(loaded, dict):
            raise ValueError(f"--conditions-file {args.conditions_file}: a JSON object is needed, not {type(loaded).__name__}")
        data.update(loaded)
    for item in args.conditions or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--conditions: {item!r} is not KEY=VALUE (e.g. dilution=400 temperature_c=20)")
        if value.strip():
            data[key.strip()] = value.strip()
        else:
            data.pop(key.strip(), None)
    try:
        return MeasurementConditions.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(x) for x in err["loc"]) or "conditions"
        raise ValueError(f"--conditions: {where}: {err['msg']} (got {err.get('input')!r})") from None


def _conditions_text(conditions: Any) -> str:
    fields = conditions.model_dump(exclude_none=True) if conditions else {}
    return ",".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in fields.items()) or "-"


@_catch
def _medium_set(args: argparse.Namespace) -> int:
    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas import Channel, ChannelCoefficients
    from phasecat.schemas.catalogue import MediumCreate

    if (args.sigma_t is None) != (args.sigma_s is None):
        raise ValueError("give --sigma-t and --sigma-s together")
    coefficients = None
    if args.sigma_t is not None:
        try:
            coefficients = {
                Channel(c): ChannelCoefficients(sigma_t=st, sigma_s=ss)
                for c, st, ss in zip(CHANNELS, args.sigma_t, args.sigma_s, strict=True)
            }
        except ValidationError as exc:
            raise ValueError(f"--sigma-t/--sigma-s: {exc.errors()[0]['msg']}") from None
    # lazy: the catalogue (SQLAlchemy, httpx, FastAPI: the [catalogue] extra), not needed for --help
    from phasecat.services.catalogue.client import CatalogueClientError
    from phasecat.services.catalogue.errors import NotFound

    b = _backend(args)
    try:
        current = b.get_medium(args.slug)
    except NotFound:
        current = None
    except CatalogueClientError as exc:
        if exc.status != 404:
            raise
        current = None
    update = {"name": args.name, "description": args.description, "tags": _parse_tags(args.tags),
              "coefficients": coefficients, "conditions": _parse_conditions(args, current)}
    try:
        if current is None:
            body = MediumCreate(**{k: v for k, v in update.items() if v is not None} | {"name": args.name or args.slug})
        else:
            body = _medium_create(current, **update)
    except ValidationError as exc:
        raise ValueError(f"{exc.errors()[0]['loc'][0]}: {exc.errors()[0]['msg']}") from None
    m = b.put_medium(args.slug, body)

    def line() -> str:
        coeff = " ".join(f"{c.value}:σt={v.sigma_t:g},σs={v.sigma_s:g}" for c, v in sorted(
            m.coefficients.items(), key=lambda kv: CHANNELS.index(kv[0].value)))
        return (f"{m.slug}: {'created' if current is None else 'updated'} name={m.name!r} "
                f"tags={','.join(m.tags) or '-'} coefficients(mm⁻¹)={coeff or '-'} "
                f"conditions={_conditions_text(m.conditions)}")

    return _answer(args, m, line)


@_catch
def _retract(args: argparse.Namespace) -> int:
    # lazy: the catalogue (SQLAlchemy, httpx, FastAPI: the [catalogue] extra), not needed for --help
    from phasecat.services.catalogue.client import summary_line

    v = _backend(args).retract(args.slug, _channel(args), args.version, args.reason)
    return _answer(args, v, lambda: f"{args.slug} {v.channel.value}: {summary_line(v)}")


@_catch
def _alias(args: argparse.Namespace) -> int:
    a = _backend(args).move_alias(args.slug, _channel(args), args.name, args.version)
    return _answer(args, a, lambda: f"{args.slug} {_channel(args)}: alias {a.name} → v{a.version} "
                                    f"(revision {a.revision})")


@_catch
def _snapshot(args: argparse.Namespace) -> int:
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


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "catalogue",
        help="serve or query the catalogue of versioned phase functions",
        description="Versioned phase functions per medium and colour channel. 'serve' runs the HTTP service; "
        "the other commands query a server (--url / PHASECAT_CATALOGUE_URL) or, without one, the database "
        "directly (--database-url / PHASECAT_DATABASE_URL).",
    )
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--url", help="catalogue server, e.g. http://127.0.0.1:8080 (default: PHASECAT_CATALOGUE_URL)"
    )
    common.add_argument(
        "--token", help="API token (default: PHASECAT_API_TOKEN); prefer the variable over this flag"
    )
    common.add_argument(
        "--database-url",
        help="database to open when no server is given (default: PHASECAT_DATABASE_URL, else "
        f"PHASECAT_DATA_DIR/catalogue.sqlite; the demo's is {DEMO_DATABASE_URL})"
    )
    common.add_argument("--json", action="store_true", help="print JSON")
    sub = p.add_subparsers(dest="catalogue_command", metavar="ACTION", required=True)

    s = sub.add_parser("serve", help="run the HTTP service (API under /api/v1, page at /)")
    s.add_argument("--host", default="127.0.0.1", help="address to listen on (default: 127.0.0.1)")
    s.add_argument("--port", type=int, default=8080, help="TCP port (default: 8080)")
    s.add_argument(
        "--database-url", help="default: PHASECAT_DATABASE_URL or sqlite:///phasecat-data/catalogue.sqlite"
    )
    s.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"],
                   help="server log level (default: info)")
    s.set_defaults(func=_serve)

    chan = argparse.ArgumentParser(add_help=False)
    chan.add_argument("--channel", "-c", dest="channel_option", metavar="CHANNEL", type=str.upper,
                      choices=list(CHANNELS), help="colour channel: R, G or B")

    s = sub.add_parser("ls", parents=[common], help="list and search media")
    s.add_argument("-q", "--q", help="search slug, name, description and tags")
    s.add_argument("--tag", help="only media with this tag")
    s.add_argument("--campaign", help="only media measured in this campaign")
    s.add_argument("--rig", help="only media measured on this rig (its rig_id)")
    s.set_defaults(func=_ls)

    s = sub.add_parser("get", parents=[common, chan],
                       help="a medium's phase function (one channel with --channel, or all)")
    s.add_argument("slug", help="medium slug, e.g. milk-diluted")
    s.add_argument("channel", nargs="?", type=str.upper, choices=list(CHANNELS), help=argparse.SUPPRESS)
    s.add_argument("--version", default="latest", help="N or an alias such as latest or recommended (default: latest)")
    s.set_defaults(func=_get)

    s = sub.add_parser("history", parents=[common, chan],
                       help="versions of one channel, newest first, with method and quality flags")
    s.add_argument("slug", help="medium slug")
    s.add_argument("channel", nargs="?", type=str.upper, choices=list(CHANNELS), help=argparse.SUPPRESS)
    s.set_defaults(func=_history)

    s = sub.add_parser("diff", parents=[common, chan], help="compare two versions angle by angle",
                       usage="phasecat catalogue diff [options] SLUG --channel CHANNEL FROM [TO]")
    s.add_argument("slug", help="medium slug")
    s.add_argument("refs", nargs="+", metavar="FROM [TO]",
                   help="versions to compare: N or an alias; TO defaults to latest")
    s.set_defaults(func=_diff)

    s = sub.add_parser("export", parents=[common, chan], help="write a version as json, csv, npz, mitsuba or mcx")
    s.add_argument("slug", help="medium slug")
    s.add_argument("channel", nargs="?", type=str.upper, choices=list(CHANNELS), help=argparse.SUPPRESS)
    s.add_argument("--format", "-f", default="json", choices=["json", "csv", "npz", "mitsuba", "mcx"],
                   help="file format (default: json)")
    s.add_argument("--version", default="latest", help="N or an alias (default: latest)")
    s.add_argument("--n", type=int, help="grid size for mitsuba / mcx (default: the format's own)")
    s.add_argument("--out", "-o", "--output", dest="output", metavar="FILE",
                   help="file to write (default: standard output)")
    s.set_defaults(func=_export)

    s = sub.add_parser(
        "publish", parents=[common], help="publish an ExtractionResult or PublishRequest JSON file"
    )
    s.add_argument("file", help="ExtractionResult (from 'phasecat extract') or PublishRequest JSON")
    s.add_argument("--medium", help="medium slug (default: the result's medium)")
    s.add_argument("--name", help="display name of the medium when it is new (default: its slug)")
    s.add_argument("--status", default="published", choices=["draft", "published"],
                   help="status of the new versions (default: published)")
    s.add_argument("--force", action="store_true",
                   help="publish even when the result carries an error-severity quality flag")
    s.set_defaults(func=_publish, creates_database=True)

    s = sub.add_parser("medium", help="set a medium's descriptive record (name, tags, coefficients, conditions)")
    msub = s.add_subparsers(dest="medium_command", metavar="ACTION", required=True)
    s = msub.add_parser("set", parents=[common],
                        help="create or update a medium; fields not given keep their value")
    s.add_argument("slug", help="medium slug, e.g. milk-diluted")
    s.add_argument("--name", help="display name (a new medium: its slug when not given)")
    s.add_argument("--description", help="free text")
    s.add_argument("--tags", help="comma list, replacing the current tags, e.g. dairy,diluted")
    s.add_argument("--sigma-t", type=coefficients_type, help="extinction σt, mm⁻¹: one value or R,G,B")
    s.add_argument("--sigma-s", type=coefficients_type, help="scattering σs, mm⁻¹: one value or R,G,B")
    s.add_argument("--conditions", nargs="+", metavar="KEY=VALUE",
                   help="measurement conditions, updating the current ones: dilution (factor ≥ 1), temperature_c "
                        "(°C), base, notes, camera; KEY= removes one, e.g. dilution=400 temperature_c=20")
    s.add_argument("--conditions-file", metavar="FILE.json",
                   help="conditions as a JSON object (applied before --conditions)")
    s.set_defaults(func=_medium_set, creates_database=True)

    s = sub.add_parser("retract", parents=[common, chan],
                       help="retract a version (kept and visible, never again latest)")
    s.add_argument("slug", help="medium slug")
    s.add_argument("--version", type=int, required=True, help="version number N")
    s.add_argument("--reason", required=True, help="why, shown with the version")
    s.set_defaults(func=_retract)

    s = sub.add_parser("alias", parents=[common, chan], help="point an alias (e.g. recommended) at a version")
    s.add_argument("slug", help="medium slug")
    s.add_argument("name", help="alias name, e.g. recommended or latest")
    s.add_argument("--version", type=int, required=True, help="version number N")
    s.set_defaults(func=_alias)

    s = sub.add_parser("snapshot", parents=[common],
                       help="write the catalogue as static HTML pages, plots and exports")
    s.add_argument("--out", required=True, metavar="DIR", help="folder to write (created when missing)")
    s.set_defaults(func=_snapshot)
