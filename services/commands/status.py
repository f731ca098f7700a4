"""``phasecat status [--campaign C]``: each frame set's state (captured … done / failed with reason)."""

from __future__ import annotations

import argparse
import json
from datetime import UTC, datetime
from typing import Any

from ..urls import sqlite_path
from ._exit import ServiceUnavailable


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("status", help="state of each frame set (captured, uploaded, queued, extracting, "
                              "done, failed)", description="Show the pipeline state of frame sets.")
    p.add_argument("--campaign", help="only this campaign")
    p.add_argument("--state", action="append", help="only sets in this state (repeatable)")
    p.add_argument("--set", dest="frame_set", help="one frame set, in full")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--outbox", help="also summarise this capture-agent outbox (SQLite file)")
    p.set_defaults(func=run)


def _age(t: datetime | None) -> str:
    if t is None:
        return "-"
    if t.tzinfo is None:
        t = t.replace(tzinfo=UTC)
    s = (datetime.now(UTC) - t).total_seconds()
    return f"{s:.0f}s ago" if s < 120 else f"{s / 60:.0f}m ago" if s < 7200 else f"{s / 3600:.1f}h ago"


def run(args: argparse.Namespace) -> int:
    # lazy: SQLAlchemy (optional extras); the settings: slow to import, not needed for --help
    from ..config import get_settings
    from ..jobs import STATES, JobStore

    settings = get_settings()
    for st in args.state or []:
        if st not in STATES:
            raise ValueError(f"--state must be one of {', '.join(STATES)}, got {st!r}")

    db_file = sqlite_path(settings.database.url)
    if db_file is not None and not db_file.exists() and not args.outbox:
        # nothing has run here yet: say so rather than create an empty database by looking
        raise ServiceUnavailable(
            f"no pipeline database at {db_file} yet (nothing was captured here; set PHASECAT_DATA_DIR or "
            "PHASECAT_DATABASE_URL to the one the capture-agent and workers use)")
    jobs = JobStore(settings.database.url)
    if args.frame_set:
        one = jobs.get(args.frame_set)
        if one is None:
            raise ValueError(f"no frame set {args.frame_set!r}")
        sets = [one]
    else:
        sets = jobs.list_sets(campaign=args.campaign, states=args.state)
    counts = jobs.counts(campaign=args.campaign)
    kinds = jobs.failure_kinds([s.frame_set_id for s in sets if s.state == "failed"])
    outbox = None
    if args.outbox:
        # lazy: the capture-agent (optional extras, not in the core install)
        from ..agent.outbox import Outbox

        box = Outbox(args.outbox)
        outbox = box.depth()
        box.close()
    if args.json:
        rows = [{**s.as_dict(), "failure_kind": kinds.get(s.frame_set_id)} for s in sets]
        print(json.dumps({"counts": counts, "frame_sets": rows, "outbox": outbox}, indent=1))
        return 0
    summary = ", ".join(f"{n} {st}" for st in STATES if (n := counts.get(st, 0)))
    print(f"{len(sets)} frame set(s){' in campaign ' + args.campaign if args.campaign else ''}: {summary or 'none'}")
    if outbox is not None:
        print("outbox: " + ", ".join(f"{k} {v}" for k, v in outbox.items()))
    if sets:
        width = max(len(s.frame_set_id) for s in sets)
        rw = max(3, *(len(s.rig_id or "-") for s in sets))
        labels = {s.frame_set_id: f"{s.state} ({kinds[s.frame_set_id]})" if s.frame_set_id in kinds else str(s.state)
                  for s in sets}
        sw = max(10, *(len(v) for v in labels.values()))
        print(f"{'FRAME SET':<{width}}  {'RIG':<{rw}}  {'STATE':<{sw}}  FRAMES  UPDATED     REASON")
        for s in sets:
            frames = f"{s.frames_uploaded}/{s.frames_expected}"
            reason = (s.reason or "").replace("\n", " ")
            print(f"{s.frame_set_id:<{width}}  {s.rig_id or '-':<{rw}}  {labels[s.frame_set_id]:<{sw}}  {frames:>6}  "
                  f"{_age(s.updated_at):<10}  {reason}".rstrip())
    return 0
