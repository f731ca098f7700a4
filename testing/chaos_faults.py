"""The faults of the rig (``phasecat.testing.chaos``), each injected while one campaign runs.

A fault is a function ``fault(ctx) -> dict``: it waits for the campaign to be under way
(:meth:`Ctx.wait_started`), breaks something, holds it for its duration, repairs it and returns the
wall-clock time it was repaired (``cleared_at``) with whatever it measured.  Durations scale with
``Ctx.scale`` (``PHASECAT_CHAOS_SCALE``).
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from .chaos_data import ChaosCampaign
from .chaos_rig import Topology
from .netns import namespace_pids
from .servers import wait_for


@dataclass
class Ctx:
    topo: Topology
    camp: ChaosCampaign
    scale: float
    jobs: Any  # JobStore, on the observer host
    bound_s: float
    notes: list[str] = field(default_factory=list)

    def states(self) -> dict[str, int]:
        try:
            return dict(self.jobs.counts(campaign=self.camp.campaign))
        except Exception:  # the database is what is down
            return {}

    def wait_started(self, n: int = 2) -> None:
        """Until ``n`` sets are extracting or done (or the bound passes: the fault then hits the submission)."""
        def started() -> bool:
            s = self.states()
            return s.get("extracting", 0) + s.get("done", 0) + s.get("failed", 0) >= n
        _until(started, self.bound_s)

    def wait_known(self, n: int = 2) -> None:
        _until(lambda: sum(self.states().values()) >= n, self.bound_s)

    def finished(self) -> bool:
        s = self.states()
        return s.get("done", 0) + s.get("failed", 0) >= self.camp.sets

    def wait_finished(self) -> bool:
        """Until every set is done or failed; False at the bound, or once no set has moved for the
        visibility timeout plus 40 s (a redelivery would have come by then: the rest is stuck)."""
        stall_s = self.topo.limits.visibility_timeout_s + 40.0
        deadline = time.monotonic() + self.bound_s
        last, moved = self.states(), time.monotonic()
        while time.monotonic() < deadline and time.monotonic() - moved < stall_s:
            if self.finished():
                return True
            now = self.states()
            if now and now != last:
                last, moved = now, time.monotonic()
            time.sleep(0.5)
        return self.finished()


def _until(cond: Callable[[], bool], timeout: float, interval: float = 0.2) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(interval)
    return False


def _ts(t: datetime | None) -> float | None:
    return None if t is None else t.timestamp()


# -- network


def worker_partition(ctx: Ctx) -> dict[str, Any]:
    ctx.wait_started()
    hold = 60.0 * ctx.scale
    ctx.topo.net.partition("w1")
    try:
        time.sleep(hold)
    finally:
        ctx.topo.net.heal("w1")
    return {"cleared_at": time.time(), "held_s": hold}


def rig_partition(ctx: Ctx) -> dict[str, Any]:
    ctx.wait_known()
    hold = 120.0 * ctx.scale
    ctx.topo.net.partition("rig")
    try:
        time.sleep(hold)
    finally:
        ctx.topo.net.heal("rig")
    return {"cleared_at": time.time(), "held_s": hold}


def netem(ctx: Ctx) -> dict[str, Any]:
    for i, host in enumerate(("w1", "w2", "rig")):
        ctx.topo.net.impair(host, delay_ms=200, loss=0.05, seed=i, duration_s=2 * ctx.bound_s + 60,
                            log=ctx.topo.work / "logs" / f"netem-{host}.log")
    try:
        ctx.wait_finished()
    finally:
        for host in ("w1", "w2", "rig"):
            ctx.topo.net.unimpair(host)
    return {"cleared_at": time.time()}


def worker_kill(ctx: Ctx) -> dict[str, Any]:
    """SIGKILL every process of w1 while it extracts; how long until its set is delivered again."""
    ns = ctx.topo.net.ns("w1")

    def victim() -> Any:
        pids = set(namespace_pids(ns))
        for st in ctx.jobs.list_sets(campaign=ctx.camp.campaign, states=["extracting"]):
            if st.worker_pid in pids:
                return st
        return None

    held = wait_for(victim, timeout=ctx.bound_s, interval=0.05, what="w1 extracting a set")
    t_kill = time.time()
    ctx.topo.net.kill_host("w1")
    ctx.topo.procs["worker-w1"].stop(timeout=10)

    def redelivered() -> float | None:
        """Seconds since the kill once another worker process holds (or has finished) the set."""
        st = ctx.jobs.get(held.frame_set_id)
        moved = st is not None and (st.state == "done" or st.worker_pid != held.worker_pid)
        return time.time() - t_kill if moved else None

    bound = ctx.topo.limits.visibility_timeout_s + 60.0
    delay = wait_for(redelivered, timeout=bound, interval=0.2, what=f"{held.frame_set_id} redelivered")
    ctx.wait_finished()
    ctx.topo.start_worker("w1")
    return {"cleared_at": t_kill, "redelivery_s": round(float(delay), 1), "victim": held.frame_set_id}


# -- servers restarted


def redis_restart(ctx: Ctx, *, persistent: bool) -> dict[str, Any]:
    """Redis stopped mid-campaign and started again 5 s later: with its append-only file (``make up``'s
    setting), or (``persistent`` False) run without persistence and killed, so it comes back empty."""
    if not persistent:
        ctx.topo.stop("redis")
        ctx.topo.start_redis(persistent=False)
    ctx.wait_started()
    ctx.topo.stop("redis", signal.SIGTERM if persistent else signal.SIGKILL)
    time.sleep(5.0)
    ctx.topo.start_redis()
    if not persistent:  # the append-only file again for the faults after this one, without a restart
        ctx.topo.redis_cli("CONFIG", "SET", "appendonly", "yes")
        ctx.topo.redis_persistent = True
    return {"cleared_at": time.time()}


def postgres_restart(ctx: Ctx) -> dict[str, Any]:
    ctx.wait_started()
    ctx.topo.stop_postgres("fast")
    time.sleep(5.0)
    ctx.topo.start_postgres()
    return {"cleared_at": time.time()}


def s3_restart(ctx: Ctx) -> dict[str, Any]:
    ctx.wait_started()
    ctx.topo.stop("s3")
    time.sleep(5.0)
    ctx.topo.start_s3()
    return {"cleared_at": time.time()}


# -- disks full


def _fill(folder: str) -> str:
    """A file that takes every free byte of ``folder``'s file system."""
    path = os.path.join(folder, "chaos-filler")
    st = os.statvfs(folder)
    subprocess.run(["fallocate", "-l", str(st.f_bavail * st.f_frsize), path], capture_output=True, timeout=60,
                   check=False)
    with open(path, "ab") as fh:  # whatever fallocate left
        try:
            while True:
                fh.write(b"\0" * 65536)
                fh.flush()
        except OSError:
            pass
    return path


def _free(path: str) -> None:
    if os.path.exists(path):
        os.unlink(path)


def worker_disk_full(ctx: Ctx) -> dict[str, Any]:
    """w1's disk full from before the first extraction (they take well under a second) to the end."""
    filler = _fill(str(ctx.topo.work / "w1" / "data"))
    t_full = time.time()
    try:
        ctx.wait_finished()
    finally:
        _free(filler)
    # the extraction keeps its frames in memory: w1 goes on extracting with no free byte
    by_w1 = [s for s in ctx.jobs.list_sets(campaign=ctx.camp.campaign, states=["done"])
             if (s.worker or "").startswith("w1@") and s.finished_at is not None and s.finished_at.timestamp() > t_full]
    return {"cleared_at": time.time(), "w1_done_while_full": len(by_w1)}


def catalogue_disk_full(ctx: Ctx) -> dict[str, Any]:
    ctx.wait_started()
    filler = _fill(str(ctx.topo.pg_data.parent))
    try:
        _until(ctx.finished, max(10.0, 60.0 * ctx.scale), interval=0.5)
    finally:
        _free(filler)
    if not ctx.topo.postgres_running():
        ctx.notes.append("PostgreSQL had stopped on the full disk; started again")
        ctx.topo.start_postgres()
    return {"cleared_at": time.time()}


#: faults after which the pipeline cannot finish every set by itself, and why (each such row says so).
#: None now: a broker restarted without persistence forgets its queued messages, and `phasecat doctor
#: --repair` sends those sets again from the requests the capture-agent kept in the store.
UNRECOVERED: dict[str, str] = {}

FAULTS: dict[str, Callable[[Ctx], dict[str, Any]]] = {
    "worker-partition": worker_partition,
    "worker-kill": worker_kill,
    "rig-partition": rig_partition,
    "redis-restart-aof": lambda ctx: redis_restart(ctx, persistent=True),
    "redis-restart-volatile": lambda ctx: redis_restart(ctx, persistent=False),
    "postgres-restart": postgres_restart,
    "s3-restart": s3_restart,
    "worker-disk-full": worker_disk_full,
    "catalogue-disk-full": catalogue_disk_full,
    "netem-delay-loss": netem,
}
