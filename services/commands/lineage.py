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
    print(f"{data['medium']} {data['channel']} v{data['version']} ({data['status']}, {data['source'] or '?'})"
          f"{': ' + data['reason'] if data['reason'] else ''}")
    print(f"  campaign {data['campaign']}, rig {data['rig_id']}, frame set {data['frame_set_id']}")
    print(f"  algorithm {data['algorithm_version']}, method {data['method']}, calibration {str(data['calibration_sha256'])[:12]}…")
    gone = sum(f.get("missing") is True for f in data["frames"])
    if gone:
        print(f"  {gone} of {len(data['frames'])} frame(s) missing from the store")
    elif not data["frames_checked"]:
        print(f"  frames not checked against the store: {data['store_error']}")
    for f in data["frames"]:
        print(f"  frame {str(f.get('sha256'))[:12]}… {f.get('file_name') or '?'} {f.get('role', '')} "
              f"rig {f.get('rig_id')} set {f.get('frame_set_id')} (v{f.get('version')}) "
              f"t={f.get('exposure_time_s')} s captured {f.get('captured_at')}"
              + ("  MISSING from the store" if f.get("missing") else ""))
    for p in data["parents"]:
        print(f"  parent v{p['version']} ({p.get('role', 'parent')}, rig {p.get('rig_id')}, {p.get('method')}): "
              f"{p.get('reason') or ''}")
    for p in data["ancestry"]:
        print(f"  ancestor v{p['version']} ({p.get('rig_id')}, {p.get('algorithm_version')}, {p.get('method')}): "
              f"{p.get('reason') or ''}")
    for q in data["quality_flags"]:
        print(f"  flag {q.get('severity')}: {q.get('code')} — {q.get('message')}")
    return 0
