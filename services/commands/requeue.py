"""``phasecat requeue [--campaign C] [--transient] [SET_ID…] [--dry-run] [--wait] [--json]``: send failed
frame sets to the workers again.

Each failed task keeps its message with the kind of its failure; ``--transient`` takes only the sets
parked because the store, broker or database stayed unreachable past the retry horizon (``failed
(transient)`` in ``phasecat status``), never those failed for a permanent cause (a corrupt RAW, invalid
physics).  Named sets are requeued whatever their kind.  See :mod:`phasecat.services.requeue`.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from ._embedded import embedded_worker
from ._exit import FAILED, OK
from ._progress import WaitStatus


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("requeue", help="send failed frame sets to the workers again (--transient: only "
                              "those the store, broker or database failed)", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("frame_sets", nargs="*", metavar="SET_ID",
                   help="these frame sets (without any: the failed sets that --campaign and --transient choose)")
    p.add_argument("--campaign", help="only this campaign's failed sets")
    p.add_argument("--transient", action="store_true", help="only sets failed (transient)")
    p.add_argument("--dry-run", action="store_true", help="print what would be requeued; send nothing")
    p.add_argument("--wait", action="store_true", help="return when every requeued set is done or failed")
    p.add_argument("--timeout-s", type=float, default=3600.0, help="with --wait: give up after this many seconds")
    p.add_argument("--no-worker", action="store_true",
                   help="embedded mode with --wait: do not start a worker (one is already running)")
    p.add_argument("--no-progress", action="store_true",
                   help="with --wait: no status line on stderr (frame sets done/failed/running per rig)")
    p.add_argument("--json", action="store_true", help='print {"requeued": N, "items": [...]}')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # lazy: the pipeline's stack (SQLAlchemy, Celery: the [pipeline] extra), not needed for --help
    from ..config import get_settings
    from ..jobs import JobStore
    from ..requeue import requeue_with_settings
    from ..waiting import wait_for_sets

    if not (args.frame_sets or args.campaign or args.transient):
        raise ValueError("name the frame sets to requeue, or choose them with --campaign and/or --transient")
    settings = get_settings()
    report = requeue_with_settings(settings, campaign=args.campaign, transient_only=args.transient,
                                   frame_set_ids=args.frame_sets, dry_run=args.dry_run)
    states: dict[str, str] = {}
    if args.wait and report.requeued:
        status = WaitStatus("requeue", enabled=not args.no_progress)
        with embedded_worker(settings, wanted=not args.no_worker, concurrency=1) as worker:
            try:
                states = wait_for_sets(JobStore(settings.database.url), report.requeued, timeout_s=args.timeout_s,
                                       outage_horizon_s=settings.database.wait_outage_horizon_s,
                                       progress=status, check=worker.check if worker else None)
            finally:
                status.close()
    if args.json:
        print(json.dumps({**report.as_dict(), "states": states}, indent=1))
    else:
        verb = "would requeue" if args.dry_run else "requeued"
        n = sum(i.action != "skipped" for i in report.items)
        print(f"{n} frame set(s) {verb}, {len(report.items) - n} skipped")
        for i in report.items:
            detail = i.reason or ", ".join(i.tasks)
            print(f"  {i.action:<13} {i.frame_set_id}  {states.get(i.frame_set_id, '')} {detail}".rstrip())
    return FAILED if any(st != "done" for st in states.values()) else OK
