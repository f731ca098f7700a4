"""``phasecat reextract (--campaign ID | --all) [--since DATE] [--method M] [--ms-correction MODE]
[--dry-run] [--wait] [--json]``: re-extract the archive's stored frame sets on the workers.

Items whose result for the new content key is already stored are skipped without a task; the others
are submitted once; per-item status is kept in SQL, so running it again resumes (see
:mod:`phasecat.services.reextract`).
"""

from __future__ import annotations

import argparse
import json
from datetime import UTC, datetime
from typing import Any

from ._argtypes import port
from ._embedded import embedded_worker
from ._exit import FAILED, FLAGGED, OK
from ._progress import WaitStatus
from ._strict import error_flags, report_flagged


def _date(text: str) -> datetime:
    try:
        t = datetime.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--since must be an ISO date or date-time, got {text!r}") from None
    return t if t.tzinfo is not None else t.replace(tzinfo=UTC)


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("reextract", help="re-extract stored frame sets (new method, options or algorithm)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--campaign", help="only this campaign's frame sets")
    which.add_argument("--all", action="store_true", help="every stored frame set")
    p.add_argument("--since", type=_date, help="only sets finished at or after this date (ISO 8601)")
    p.add_argument("--method", choices=["paper", "exact", "inverse"], help="estimator of the new extraction")
    p.add_argument("--ms-correction", choices=["auto", "on", "off"], help="multiple-scattering correction")
    p.add_argument("--publish", choices=["draft", "published"],
                   help="catalogue status of the new versions (default: the worker's PHASECAT_PUBLISH)")
    p.add_argument("--dry-run", action="store_true", help="print what would run; run nothing")
    p.add_argument("--wait", action="store_true", help="return when every submitted item is done or failed")
    p.add_argument("--timeout-s", type=float, default=3600.0, help="with --wait: give up after this many seconds")
    p.add_argument("--no-worker", action="store_true",
                   help="embedded mode with --wait: do not start a worker (one is already running)")
    p.add_argument("--concurrency", type=int, default=1, help="embedded worker processes (with --wait)")
    p.add_argument("--metrics-port", type=port, help="serve the items gauges on /metrics while waiting")
    p.add_argument("--strict", action="store_true",
                   help=f"with --wait: exit with status {FLAGGED} when a new result carries a quality flag of severity "
                   "error (the results are still stored)")
    p.add_argument("--no-progress", action="store_true",
                   help="with --wait: no status line on stderr (frame sets done/failed/running per rig)")
    p.add_argument("--json", action="store_true",
                   help='print {"items", "submitted", "would_submit", "skipped", "failed", …}')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # lazy: the pipeline (SQLAlchemy, Celery: optional extras), the schemas, the settings
    from phasecat.schemas import EstimatorMethod, MsCorrection

    from ..config import get_settings
    from ..reextract import items_collector, reextract

    if args.strict and not (args.wait and not args.dry_run):
        raise ValueError("--strict needs --wait (and no --dry-run): the flags are known once the items are done")
    settings = get_settings()
    if args.metrics_port:
        # lazy: prometheus_client (optional extras, not in the core install)
        from .. import metrics

        metrics.serve(args.metrics_port, collectors=[items_collector(settings.database.url)])
    wanted = args.wait and not args.dry_run and not args.no_worker
    status = WaitStatus("reextract", enabled=args.wait and not args.dry_run and not args.no_progress)
    with embedded_worker(settings, wanted=wanted, concurrency=args.concurrency) as worker:
        try:
            report = reextract(
                settings, campaign=None if args.all else args.campaign, since=args.since,
                method=EstimatorMethod(args.method) if args.method else None,
                ms_correction=MsCorrection(args.ms_correction) if args.ms_correction else None,
                dry_run=args.dry_run, publish_status=args.publish, wait=args.wait, progress=status,
                timeout_s=args.timeout_s, check=worker.check if worker else None,
            )
        finally:
            status.close()
    if args.json:
        print(json.dumps(report.as_dict(), indent=1))
    else:
        verb = "would submit" if args.dry_run else "submitted"
        print(f"{len(report.items)} item(s): {report.submitted} {verb}, {report.skipped} skipped (result stored), "
              f"{report.failed} failed" + (f", {report.done} done" if args.wait else "")
              + (f", {report.elsewhere} already planned by another run (not sent again)" if report.elsewhere else ""))
        for i in report.items:
            if args.dry_run or i.action in ("failed",):
                action = f"would {i.action}" if args.dry_run and i.action in ("submit", "resubmit") else i.action
                print(f"  {action:<15} {i.source}  {i.why or i.reason or ''}")
    if report.failed:
        return FAILED
    done = [i.frame_set_id for i in report.items if i.frame_set_id and i.action != "failed"]
    if args.strict and (flagged := error_flags(settings, done)):
        report_flagged("reextract", flagged)
        return FLAGGED
    return OK
