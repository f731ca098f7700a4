"""``phasecat lineage SLUG --channel G [--version N] [--json]``: everything behind a catalogue version —
frames (sha256, object key, rig, campaign, capture time, exposure), calibration and its hash, algorithm
and options, coefficients, quality flags, parents and the reason for each version."""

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
    p.set_defaults(func=run)


def lineage(database_url: str, slug: str, channel: str, version: str) -> dict[str, Any]:
    # lazy: the catalogue (SQLAlchemy: optional extra) and the schemas
    from phasecat.schemas import Channel

    from ..catalogue.errors import CatalogueError
    from ..catalogue.lineage import version_lineage
    from ..catalogue.repository import Catalogue

    catalogue = Catalogue.from_url(database_url)
    try:
        with catalogue.sessions() as s:
            return version_lineage(s, slug, Channel(channel), version).model_dump(mode="json")
    except CatalogueError as exc:
        raise ValueError(exc.detail) from None


def run(args: argparse.Namespace) -> int:
    # lazy: the settings: slow to import, not needed for --help
    from ..config import get_settings

    data = lineage(get_settings().database.url, args.slug, args.channel, args.version)
    if args.json:
        print(json.dumps(data, indent=1, default=str))
        return 0
    print(f"{data['medium']} {data['channel']} v{data['version']} ({data['status']}, {data['source'] or '?'})"
          f"{': ' + data['reason'] if data['reason'] else ''}")
    print(f"  campaign {data['campaign']}, rig {data['rig_id']}, frame set {data['frame_set_id']}")
    print(f"  algorithm {data['algorithm_version']}, method {data['method']}, calibration {str(data['calibration_sha256'])[:12]}…")
    for f in data["frames"]:
        print(f"  frame {str(f.get('sha256'))[:12]}… {f.get('object_key', '')} {f.get('role', '')} "
              f"t={f.get('exposure_time_s')} s captured {f.get('captured_at')}")
    for p in data["parents"]:
        print(f"  parent v{p['version']} ({p.get('role', 'parent')}, rig {p.get('rig_id')}, {p.get('method')}): "
              f"{p.get('reason') or ''}")
    for p in data["ancestry"]:
        print(f"  ancestor v{p['version']} ({p.get('rig_id')}, {p.get('algorithm_version')}, {p.get('method')}): "
              f"{p.get('reason') or ''}")
    for q in data["quality_flags"]:
        print(f"  flag {q.get('severity')}: {q.get('code')} — {q.get('message')}")
    return 0
