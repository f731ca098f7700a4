"""The multi-host fault rig: ``make chaos`` (``python -m phasecat.testing.chaos``).

Builds the distributed topology on network-namespace hosts (:mod:`phasecat.testing.chaos_rig`), then,
for each fault of :mod:`phasecat.testing.chaos_faults`, runs one campaign of ``--sets`` frame sets over
two rigs (``phasecat campaign run`` on the rig host), injects the fault while it runs, waits until
every set is done or failed, runs ``phasecat requeue`` for the failed ones and counts, per fault:

* ``submitted``: frame sets of the campaign; ``done``/``failed``: their states before the requeue;
  ``requeued`` and ``done_after_requeue``; ``stuck``: sets neither done nor failed at the end;
* ``duplicates``: catalogue versions beyond one per set; ``lost``: frames that never reached a set (in
  no set of the job tables, no catalogue version's lineage, no outbox set the job tables know);
  ``reuploads``: frames whose bytes the agent sent more than once;
* ``versions_via_api``: versions the catalogue HTTP API lists for the campaign's medium (asked from the
  observer host, apart from everything the pipeline itself reads);
* ``recover_s``: from the repair of the fault to the last set done (after the requeue, where one ran);
  ``redelivery_s`` (worker killed): from the kill to its set's next delivery.

It writes ``--report`` (``chaos-report.json``: ``{"rows": [...], ...}``) and prints a table.  Durations
scale with ``--scale`` (default ``PHASECAT_CHAOS_SCALE`` or 1): partitions 60 s (worker) and 120 s
(rig); the visibility timeout is ``max(20, 60 × scale)`` s.  Needs root.  The namespaces, mounts and
processes are removed on exit, and those of an earlier run that crashed before it.
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from .chaos_data import ChaosCampaign, write_campaign
from .chaos_faults import FAULTS, UNRECOVERED, Ctx
from .chaos_rig import Limits, Topology
from .netns import available, entered, remove_leftovers

COLUMNS = ("fault", "submitted", "done", "failed", "requeued", "done_after_requeue", "stuck", "duplicates", "lost",
           "reuploads", "versions_via_api", "recover_s", "redelivery_s")


def _api_versions(topo: Topology, medium: str) -> list[dict[str, Any]]:
    items: list[dict[str, Any]] = []
    path = f"/api/v1/media/{medium}/phase-functions/G/versions?limit=100&status=all"
    for _ in range(100):  # pages
        page = topo.http_json(path)
        items.extend(page["items"])
        nxt = page.get("next_cursor") or page.get("next")
        if not nxt:
            break
        path = f"/api/v1/media/{medium}/phase-functions/G/versions?limit=100&status=all&cursor={nxt}"
    return items


def _versions_and_frames(topo: Topology, medium: str) -> tuple[int, int, set[str]]:
    """(versions listed, versions beyond one per frame set, frames behind them), from the catalogue API."""
    try:
        versions = _api_versions(topo, medium)
    except Exception:  # no version at all: the medium may not exist
        return 0, 0, set()
    sets: list[str] = []
    frames: set[str] = set()
    for v in versions:
        lin = topo.http_json(f"/api/v1/media/{medium}/phase-functions/G/versions/{v['version']}/lineage")
        sets.append(str(lin.get("frame_set_id")))
        frames.update(f["sha256"] for f in lin.get("frames", []))
    return len(versions), len(sets) - len(set(sets)), frames


def _outbox(topo: Topology, camp: ChaosCampaign, known_sets: set[str]) -> tuple[int, set[str]]:
    """From the rig's outboxes: frames whose bytes were sent more than once, and the frames stored in a set
    that the job tables know."""
    from phasecat.services.agent.outbox import Outbox

    paths = set(camp.frames.values())
    reuploads, in_sets = 0, set[str]()
    for box_path in (topo.work / "rig" / "data" / "agent").glob("outbox-*.sqlite"):
        box = Outbox(box_path)
        try:
            reuploads += sum(max(0, f.uploads - 1) for f in box.all_frames() if f.path in paths)
            for s in box.all_sets():
                if s.frame_set_id in known_sets:
                    in_sets.update(f.sha256 for f in box.frames_of(s.set_key) if f.state == "stored")
        finally:
            box.close()
    return reuploads, in_sets


def _last_done(ctx: Ctx) -> float | None:
    ends = [s.finished_at.timestamp() for s in ctx.jobs.list_sets(campaign=ctx.camp.campaign, states=["done"])
            if s.finished_at is not None]
    return max(ends) if ends else None


def _wait(cond: Any, timeout: float, interval: float = 0.5) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if cond():
                return True
        except Exception:  # noqa: S112 - a server coming back
            pass
        time.sleep(interval)
    return False


def _doctor(topo: Topology, ctx: Ctx, camp: ChaosCampaign, bound_s: float) -> int:
    """Sets neither done nor failed once nothing moves: ``phasecat doctor --repair`` (the reconciler a
    deployment runs on a timer) sends them again; its staleness bound is the rig's visibility timeout, which
    the stall that ended the wait has already outlasted.  Returns the problems it repaired."""
    s = ctx.states()
    if s.get("done", 0) + s.get("failed", 0) >= camp.sets:
        return 0
    stale = f"{topo.limits.visibility_timeout_s:g}"
    dr = topo.run_cli("obs", "doctor", "--repair", "--json", timeout=bound_s, env={"PHASECAT_DOCTOR_STALE_S": stale})
    if dr.returncode not in (0, 3):
        ctx.notes.append(f"doctor exit {dr.returncode}: {dr.stderr.strip()[-300:]}")
        return 0
    repaired = sum(1 for p in json.loads(dr.stdout).get("problems", []) if p.get("repaired"))
    ctx.notes.append(f"doctor --repair: {repaired} repaired")
    ctx.wait_finished()
    return repaired


def run_fault(topo: Topology, name: str, camp: ChaosCampaign, *, scale: float, bound_s: float) -> dict[str, Any]:
    from phasecat.services.jobs import JobStore

    jobs = JobStore(topo.database_url)
    ctx = Ctx(topo=topo, camp=camp, scale=scale, jobs=jobs, bound_s=bound_s)
    t0 = time.time()
    run = topo.spawn(f"campaign-{name}", "rig", topo.cli("campaign", "run", str(camp.manifest), "--no-worker",
                                                         "--json"))
    try:
        info = FAULTS[name](ctx)
    except Exception as exc:  # the row records it and fails; the next fault still runs
        ctx.notes.append(f"fault injection failed: {exc}")
        info = {"cleared_at": time.time()}
    _wait(lambda: not run.alive(), bound_s)
    if run.alive():
        ctx.notes.append("campaign run still submitting at the bound; stopped")
        run.stop()
    ctx.wait_finished()
    doctor = _doctor(topo, ctx, camp, bound_s)
    before = ctx.states()
    failed = before.get("failed", 0)
    reasons = sorted({(s.reason or "")[:200] for s in jobs.list_sets(campaign=camp.campaign) if s.reason})
    requeued = 0
    if failed:
        rq = topo.run_cli("obs", "requeue", "--campaign", camp.campaign, "--json", timeout=bound_s)
        if rq.returncode == 0:
            requeued = int(json.loads(rq.stdout).get("requeued", 0))
        else:
            ctx.notes.append(f"requeue exit {rq.returncode}: {rq.stderr.strip()[-300:]}")
        ctx.wait_finished()
    after = ctx.states()
    n_versions, duplicates, api_frames = _versions_and_frames(topo, camp.medium)
    reached: set[str] = set(api_frames)
    known = {st.frame_set_id for st in jobs.list_sets(campaign=camp.campaign)}
    for fsid in known:
        reached.update(sha for sha, _ in jobs.frames_of(fsid))
    reuploads, in_outbox_sets = _outbox(topo, camp, known)
    reached |= in_outbox_sets
    last = _last_done(ctx)
    cleared = float(info.get("cleared_at", t0))
    row: dict[str, Any] = {
        "fault": name,
        "submitted": camp.sets,
        "done": before.get("done", 0),
        "failed": failed,
        "requeued": requeued,
        "done_after_requeue": after.get("done", 0),
        "stuck": camp.sets - after.get("done", 0) - after.get("failed", 0),
        "duplicates": duplicates,
        "lost": len(set(camp.frames) - reached),
        "reuploads": reuploads,
        "versions_via_api": n_versions,
        "recover_s": None if last is None else round(max(0.0, last - cleared), 1),
        "redelivery_s": info.get("redelivery_s"),
        "wall_s": round(time.time() - t0, 1),
        "doctor_repaired": doctor,
        "errors": reasons[:3],
        "notes": ctx.notes + [f"{k}={v}" for k, v in info.items() if k not in ("cleared_at", "redelivery_s")],
    }
    if row["stuck"] and name in UNRECOVERED:
        row["notes"].append(UNRECOVERED[name])
    return row


def print_table(rows: list[dict[str, Any]], out: Any = sys.stdout) -> None:
    heads = ("fault", "sub", "done", "fail", "rq", "done'", "stuck", "dup", "lost", "reup", "api", "recover_s",
             "redeliv_s")
    widths = [max(len(h), *(len(_cell(r.get(c))) for r in rows)) for h, c in zip(heads, COLUMNS, strict=True)]
    print("  ".join(h.ljust(w) for h, w in zip(heads, widths, strict=True)), file=out)
    for r in rows:
        print("  ".join(_cell(r.get(c)).ljust(w) for c, w in zip(COLUMNS, widths, strict=True)), file=out)


def _cell(v: Any) -> str:
    return "-" if v is None else str(v)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--report", type=Path, default=Path("chaos-report.json"))
    p.add_argument("--scale", type=float, default=float(os.environ.get("PHASECAT_CHAOS_SCALE", "1")))
    p.add_argument("--sets", type=int, default=int(os.environ.get("PHASECAT_CHAOS_SETS", "30")))
    p.add_argument("--only", default="", help="comma-separated faults (default: all): " + ", ".join(FAULTS))
    args = p.parse_args(argv)
    why = available()
    if why:
        print(f"chaos: {why}", file=sys.stderr)
        return 2
    faults = [f for f in args.only.split(",") if f] or list(FAULTS)
    unknown = [f for f in faults if f not in FAULTS]
    if unknown:
        print(f"chaos: --only {','.join(unknown)}: unknown fault (known: {', '.join(FAULTS)})", file=sys.stderr)
        return 2
    for name in remove_leftovers():
        print(f"chaos: removed {name}, left by an earlier run")
    limits = Limits(visibility_timeout_s=max(20.0, 60.0 * args.scale))
    topo = Topology(limits=limits)
    atexit.register(topo.down)
    # SIGTERM (a timeout, a CI cancel) unwinds like Ctrl-C: the finally below removes everything
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    t_start = time.time()
    rows: list[dict[str, Any]] = []
    try:
        campaigns = {f: write_campaign(topo.work / "campaigns" / f, campaign=f"chaos-{f}", sets=args.sets, seed=i + 1)
                     for i, f in enumerate(faults)}
        topo.up()
        bound_s = 120.0 + 120.0 * args.scale
        with entered(topo.net.ns("obs")):
            for f in faults:
                row = run_fault(topo, f, campaigns[f], scale=args.scale, bound_s=bound_s)
                rows.append(row)
                print(f"chaos: {f}: done {row['done']}/{row['submitted']}, failed {row['failed']}, after requeue "
                      f"{row['done_after_requeue']}, duplicates {row['duplicates']}, lost {row['lost']} "
                      f"({row['wall_s']} s)", flush=True)
    finally:
        report = {"rows": rows, "scale": args.scale, "sets": args.sets, "wall_s": round(time.time() - t_start, 1),
                  "visibility_timeout_s": limits.visibility_timeout_s, "cpu": _cpu(),
                  "logs": str(topo.work / "logs")}
        args.report.write_text(json.dumps(report, indent=1), encoding="utf-8")
        if os.environ.get("PHASECAT_CHAOS_KEEP_LOGS"):
            keep = Path(os.environ["PHASECAT_CHAOS_KEEP_LOGS"])
            subprocess.run(["cp", "-r", str(topo.work / "logs"), str(keep)], check=False)
        topo.down()
    print_table(rows)
    print(f"chaos: {len(rows)} faults in {report['wall_s']} s; report in {args.report}")
    bad = [r["fault"] for r in rows if r["duplicates"] or r["lost"]
           or (r["done_after_requeue"] != r["submitted"] and r["fault"] not in UNRECOVERED)]
    return 1 if bad or len(rows) != len(faults) else 0


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return f"{line.split(':', 1)[1].strip()}, {os.cpu_count()} CPUs"
    except OSError:
        pass
    return f"{os.cpu_count()} CPUs"


if __name__ == "__main__":
    sys.exit(main())
