"""``phasecat campaign validate|run|status|report MANIFEST``: a multi-rig campaign from its YAML manifest.

* ``validate``: read the manifest, resolve calibrations and frame globs; refusals name the field and value.
* ``run``: every capture through the capture-agent path (outbox, store, queue); ``--wait`` follows the
  frame sets to done/failed with a progress bar (in embedded mode it starts a worker for the run unless
  ``--no-worker``).
* ``status``: frame sets by state per (medium, rig) (``--json`` for scripts).
* ``report --out DIR``: ``DIR/index.html`` (no server needed) and ``DIR/report.json``; publishes each
  medium's combination to the catalogue (``--no-publish`` to skip).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from ._embedded import embedded_worker
from ._exit import BAD_INPUT, FAILED, FLAGGED, OK
from ._output import check_output_path
from ._progress import WaitStatus
from ._strict import error_flags, report_flagged


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("campaign", help="multi-rig campaigns from a YAML manifest",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="campaign_command", metavar="ACTION", required=True)
    _action(sub, "validate", run_validate, help="check a manifest (fields, rigs, calibrations, frame globs)",
            json_help="print the validated manifest as JSON")
    r = _action(sub, "run", run_run, help="ingest the captures through the capture-agent path",
                json_help="print the run's outcome as JSON")
    r.add_argument("--wait", action="store_true", help="return when every frame set is done or failed")
    r.add_argument("--timeout-s", type=float, default=3600.0, help="give up waiting after this many seconds")
    r.add_argument("--no-worker", action="store_true",
                   help="embedded mode: do not start a worker for the run (one is already running)")
    r.add_argument("--concurrency", type=int, default=1, help="embedded worker processes (with --wait)")
    r.add_argument("--strict", action="store_true",
                   help=f"with --wait: exit with status {FLAGGED} when a finished frame set's result carries a quality "
                   "flag of severity error (the results are still stored and published)")
    r.add_argument("--no-progress", action="store_true",
                   help="with --wait: no status line on stderr (frame sets done/failed/running per rig)")
    _action(sub, "status", run_status, help="progress by state per (medium, rig)",
            json_help="print the progress as JSON (for scripts)")
    o = _action(sub, "report", run_report,
                help="combine the rigs, check their consistency, write DIR/index.html + report.json",
                json_help="print report.json on stdout too")
    o.add_argument("--out", required=True, metavar="DIR", help="output folder (created when missing; not a file)")
    o.add_argument("--no-publish", action="store_true", help="do not publish the combinations to the catalogue")


def _action(sub: Any, name: str, func: Any, *, help: str, json_help: str) -> argparse.ArgumentParser:
    """One ``campaign ACTION MANIFEST [--json]`` sub-command; the caller adds its own options."""
    a: argparse.ArgumentParser = sub.add_parser(name, help=help)
    a.add_argument("manifest", help="the campaign manifest (YAML)")
    a.add_argument("--json", action="store_true", help=json_help)
    a.set_defaults(func=func)
    return a


def _manifest(path: str) -> Any:
    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas.campaign import CampaignManifest

    return CampaignManifest.from_file(path)


def run_validate(args: argparse.Namespace) -> int:
    m = _manifest(args.manifest)
    summary = {"campaign": m.campaign, "channels": [c.value for c in m.channels],
               "media": [x.slug for x in m.media], "rigs": [x.id for x in m.rigs],
               "captures": [{"medium": c.medium, "rig": c.rig, "frames": len(m.capture_frames(i)),
                             "darks": len(m.capture_darks(i))} for i, c in enumerate(m.captures)]}
    notes = [n for i in range(len(m.captures)) if (n := m.dark_note(i)) is not None]
    if args.json:
        print(json.dumps({**summary, "notes": notes}, indent=1))
    else:
        print(f"{args.manifest}: campaign {m.campaign!r} is valid — {len(m.media)} media, {len(m.rigs)} rigs, "
              f"{len(m.captures)} captures ({sum(c['frames'] for c in summary['captures'])} frames)")
        for n in notes:
            print(f"  note: {n}")
    return 0


def run_run(args: argparse.Namespace) -> int:
    # lazy: the pipeline (SQLAlchemy, Celery: optional extras) and the settings
    from ..campaign import run_campaign
    from ..config import get_settings

    if args.strict and not args.wait:
        raise ValueError("--strict needs --wait: the flags are known once the frame sets are done")
    m = _manifest(args.manifest)
    settings = get_settings()
    status = WaitStatus("campaign run", enabled=args.wait and not args.no_progress)
    try:
        with embedded_worker(settings, wanted=args.wait and not args.no_worker,
                             concurrency=args.concurrency) as worker:
            result = run_campaign(m, settings, wait=args.wait, progress=status,
                                  timeout_s=args.timeout_s, check=worker.check if worker else None,
                                  log_line=(lambda s: None) if args.json else _say)
    except Exception as exc:
        line = _stopped(exc, settings)
        if line is None:
            raise
        print(f"phasecat campaign run: error: {line}", file=sys.stderr)
        return FAILED if isinstance(exc, TimeoutError) else BAD_INPUT
    finally:
        status.close()
    if args.json:
        print(json.dumps(result.as_dict(), indent=1))
    else:
        n = len(result.frame_set_ids)
        if args.wait:
            failed = [i for i, st in result.states.items() if st == "failed"]
            print(f"{n} frame set(s): {n - len(failed)} done, {len(failed)} failed in {result.wall_s:.0f} s")
        else:
            print(f"{n} frame set(s) queued; follow them with: phasecat campaign status {args.manifest}")
    if any(st == "failed" for st in result.states.values()):
        return FAILED
    if args.strict and (flagged := error_flags(settings, result.frame_set_ids)):
        report_flagged("campaign run", flagged)
        return FLAGGED
    return OK


def _say(line: str) -> None:
    print(line, flush=True)  # seen at once, even through a pipe or a log file


def _stopped(exc: Exception, settings: Any) -> str | None:
    """One line for a run stopped by a full disk, a capture-agent refusal or a bound; None otherwise."""
    from ..agent.uploader import AgentFatal
    from ..campaign import CampaignStalled, disk_full

    full = disk_full(exc)
    if full is not None:
        return (f"the disk is full ({full}); free space on the data folder's disk ({settings.paths.data_dir}) "
                "or grow it, then run the same command again: it resumes where it stopped, nothing taken is lost")
    if isinstance(exc, AgentFatal | CampaignStalled | TimeoutError):
        return str(exc)
    return None


def run_status(args: argparse.Namespace) -> int:
    # lazy: the pipeline (SQLAlchemy, Celery: optional extras) and the settings
    from ..campaign import campaign_status
    from ..config import get_settings

    st = campaign_status(_manifest(args.manifest), get_settings())
    if args.json:
        print(json.dumps(st, indent=1))
        return 0
    totals = ", ".join(f"{n} {k}" for k, n in sorted(st["totals"].items())) or "nothing captured yet"
    print(f"campaign {st['campaign']}: {totals}{' (complete)' if st['complete'] else ''}")
    width = max(len(r["medium"]) for r in st["pairs"])
    for r in st["pairs"]:
        states = ", ".join(f"{n} {k}" for k, n in sorted(r["states"].items())) or "-"
        rx = ", ".join(f"{n} {k}" for k, n in sorted(r["reextractions"].items()))
        print(f"  {r['medium']:<{width}}  {r['rig']:<10}  {states}{'  (re-extractions: ' + rx + ')' if rx else ''}")
    return 0


def run_report(args: argparse.Namespace) -> int:
    # lazy: the pipeline (SQLAlchemy, Celery: optional extras) and the settings
    from ..campaign import campaign_report
    from ..config import get_settings

    check_output_path(args.out, option="--out", directory=True)
    report, index, data = campaign_report(_manifest(args.manifest), get_settings(), args.out,
                                          publish=not args.no_publish)
    if args.json:
        print(json.dumps({"index": str(index), "report": str(data),
                          "media": [{"slug": m.slug, "rigs": [{"rig": r.rig, "chi2_per_dof": r.chi2_per_dof,
                                                               "flagged": r.flagged} for r in m.rigs],
                                     "combined_versions": {c.value: v for c, v in
                                                           (m.combined.catalogue_versions if m.combined else {}).items()}}
                                    for m in report.media]}, indent=1))
        return 0
    for m in report.media:
        rigs = "; ".join(f"{r.rig} χ²/dof {r.chi2_per_dof:.2f}{' FLAGGED' if r.flagged else ''}"
                         if r.chi2_per_dof is not None else r.rig for r in m.rigs)
        versions = ", ".join(f"{c.value} v{v}" for c, v in sorted((m.combined.catalogue_versions if m.combined else {}).items()))
        print(f"{m.slug}: {rigs}" + (f" → combined {versions}" if versions else ""))
    print(f"report: {index} ({data})")
    return 0
