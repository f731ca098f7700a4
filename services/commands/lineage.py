"""``phasecat lineage SLUG --channel G [--version N] [--url URL] [--json]``: everything behind a catalogue
version — every frame its numbers depend on, through any number of parents (sha256, file name, role,
rig, frame set, object key, capture time, exposure), calibration and its hash,
algorithm and options, coefficients, quality flags, parents and the reason for each version.  Each
frame is checked against the object store: one whose object is gone is marked missing (``"missing": true``
in the JSON).

Read through the catalogue service: the database itself, or a catalogue server with ``--url``."""

from __future__ import annotations

import argparse
import json
from typing import Any

from ._argtypes import CHANNELS


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("lineage", help="where a catalogue version comes from", description=__doc__)
    p.add_argument("slug", help="the medium")
    p.add_argument("--channel", required=True, choices=list(CHANNELS), help="colour channel")
    p.add_argument("--version", default="latest", help="version number or alias (default latest)")
    p.add_argument("--json", action="store_true", help="print the lineage as JSON")
    p.add_argument("--url", help="a catalogue server to ask (default: the database, PHASECAT_DATABASE_URL)")
    p.add_argument("--token", help="API token for --url (default: PHASECAT_API_TOKEN)")
    p.set_defaults(func=run)


def lineage(database_url: str | None, slug: str, channel: str, version: str, *, url: str | None = None,
            token: str | None = None) -> dict[str, Any]:
    """The lineage of a version as JSON data, from the catalogue server at ``url`` or the database."""
    # lazy: the catalogue (SQLAlchemy, httpx: optional extras) and the schemas
    from ..catalogue.errors import CatalogueClientError, CatalogueError, CatalogueUnavailable
    from ..catalogue.factory import open_catalogue

    if not url and database_url:
        from .catalogue.common import require_existing_sqlite

        require_existing_sqlite(database_url)  # reading never creates a database
    catalogue = open_catalogue(url, database_url=database_url, token=token)
    try:
        return catalogue.lineage(slug, channel, version).model_dump(mode="json")
    except CatalogueUnavailable:
        raise  # a service that cannot be reached, not bad input: the CLI's own message and status
    except CatalogueError as exc:
        raise ValueError(exc.detail) from None
    except CatalogueClientError as exc:
        raise ValueError(str(exc)) from None
    finally:
        catalogue.close()


def mark_missing(data: dict[str, Any], store: Any) -> None:
    """Give each frame ``missing``: True when its object is gone from ``store``, False when it is there; None
    (and ``frames_checked`` False) when the store cannot be asked."""
    from ..stores import StoreError

    data["frames_checked"] = True
    try:
        for f in data["frames"]:
            key = f.get("object_key")
            f["missing"] = None if not key else not store.exists(str(key))
    except StoreError as exc:
        data["frames_checked"], data["store_error"] = False, str(exc)
        for f in data["frames"]:
            f["missing"] = None


def run(args: argparse.Namespace) -> int:
    # lazy: the settings: slow to import, not needed for --help
    from ..config import get_settings

    settings = get_settings()
    token = args.token
    if args.url and token is None and settings.catalogue.api_token is not None:
        token = settings.catalogue.api_token.get_secret_value()
    data = lineage(settings.database.url, args.slug, args.channel, args.version, url=args.url, token=token)
    # lazy: the store (the minio SDK for s3://)
    from ..stores import open_store

    mark_missing(data, open_store(settings))
    if args.json:
        print(json.dumps(data, indent=1, default=str))
        return 0
    print(lineage_text(data))
    return 0


def _joined(*parts: tuple[str, Any]) -> str:
    """``label value`` pairs joined by commas, leaving out every value that is not known (None, empty)."""
    return ", ".join(f"{label} {value}".strip() for label, value in parts if value not in (None, "", []))


def lineage_text(data: dict[str, Any]) -> str:
    """The lineage for a person: one line per fact that is known (nothing printed as ``None``)."""
    head = f"{data['medium']} {data['channel']} v{data['version']} ({_joined(('', data['status']), ('', data['source']))})"
    lines = [head + (f": {data['reason']}" if data.get("reason") else "")]
    where = _joined(("campaign", data.get("campaign")), ("rig", data.get("rig_id")),
                    ("frame set", data.get("frame_set_id")))
    if where:
        lines.append(f"  {where}")
    cal = data.get("calibration_sha256")
    how = _joined(("algorithm", data.get("algorithm_version")), ("method", data.get("method")),
                  ("calibration", f"{cal[:12]}…" if cal else None))
    if how:
        lines.append(f"  {how}")
    gone = sum(f.get("missing") is True for f in data["frames"])
    if gone:
        lines.append(f"  {gone} of {len(data['frames'])} frame(s) missing from the store")
    elif data.get("frames_checked") is False and data.get("store_error"):
        lines.append(f"  frames not checked against the store: {data['store_error']}")
    for f in data["frames"]:
        sha = f.get("sha256")
        t = f.get("exposure_time_s")
        lines.append("  frame " + " ".join(str(x) for x in (
            f"{sha[:12]}…" if sha else None, f.get("file_name") or f.get("object_key"), f.get("role"),
            f"rig {f['rig_id']}" if f.get("rig_id") else None,
            f"set {f['frame_set_id']}" if f.get("frame_set_id") else None,
            f"(v{f['version']})" if f.get("version") is not None else None,
            f"t={t:g} s" if isinstance(t, (int, float)) else None,
            f"captured {f['captured_at']}" if f.get("captured_at") else None,
            "MISSING from the store" if f.get("missing") else None) if x))
    for p in data["parents"]:
        kind = _joined(("", p.get("role") or "parent"), ("rig", p.get("rig_id")), ("", p.get("method")))
        lines.append(f"  parent v{p['version']} ({kind})" + (f": {p['reason']}" if p.get("reason") else ""))
    for p in data["ancestry"]:
        kind = _joined(("rig", p.get("rig_id")), ("", p.get("algorithm_version")), ("", p.get("method")))
        lines.append(f"  ancestor v{p['version']}" + (f" ({kind})" if kind else "")
                     + (f": {p['reason']}" if p.get("reason") else ""))
    for q in data["quality_flags"]:
        lines.append(f"  flag {q.get('severity')}: {q.get('code')} — {q.get('message')}")
    return "\n".join(lines)
