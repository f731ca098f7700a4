"""A bounded load run: N frame sets through the capture-agent and W worker processes (Redis + versitygw).

Used by tests/system/services/test_pipeline_load.py (30 sets) and bench/bench_pipeline.py (200 sets).
"""

from __future__ import annotations

import hashlib
import statistics
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from phasecat.services.agent.outbox import Outbox
from phasecat.services.jobs import JobStore
from phasecat.services.keys import frame_key
from phasecat.services.stores import open_store
from phasecat.testing.frames import FrameFactory
from phasecat.testing.servers import (
    Process,
    RedisServer,
    VersityGW,
    agent_argv,
    pipeline_env,
    settings_for,
    wait_for,
    worker,
    worker_ready,
)

#: upload: first frame noticed → last frame stored (agent); publish: → messages sent (agent);
#: dispatch: last frame stored → extraction started (publish + queue wait); extract: in the worker;
#: end_to_end: first frame noticed → result stored
STAGES = ("upload", "publish", "dispatch", "extract", "end_to_end")


@dataclass
class LoadReport:
    n_sets: int
    n_workers: int
    done: int
    failed: int
    frames_stored: int
    frames_expected: int
    results: int
    duplicate_uploads: int
    wall_s: float
    throughput_sets_per_min: float
    latency_s: dict[str, list[float]] = field(default_factory=dict)

    def percentiles(self, stage: str) -> tuple[float, float, float]:
        xs = sorted(self.latency_s[stage])
        if not xs:
            return (float("nan"),) * 3
        q = statistics.quantiles(xs, n=20, method="inclusive") if len(xs) > 1 else [xs[0]] * 19
        return statistics.median(xs), q[18], xs[-1]


def _ts(t: datetime | float | None) -> float:
    if t is None:
        return float("nan")
    if isinstance(t, float):
        return t
    return (t if t.tzinfo else t.replace(tzinfo=UTC)).timestamp()


def run_load(workdir: Path, *, redis_bin: str, vgw_bin: str, n_sets: int, n_workers: int = 2,
             timeout_s: float = 600.0, factory: FrameFactory | None = None, interval_s: float = 0.0) -> LoadReport:
    """``interval_s`` = 0: every set written at once (a backlog); > 0: one set every ``interval_s`` seconds."""
    factory = factory or FrameFactory()
    redis = RedisServer(redis_bin, workdir / "redis").start()
    s3 = VersityGW(vgw_bin, workdir / "s3").start()
    env = pipeline_env(data_dir=workdir / "data", broker_url=redis.url, result_backend=redis.url.replace("/0", "/1"),
                       store_url=s3.url())
    incoming = workdir / "incoming"
    incoming.mkdir(parents=True)
    cal = factory.write_calibration(workdir / "rig.json")
    workers = [worker(env, workdir / f"worker{i}.log", concurrency=1) for i in range(n_workers)]
    agent = Process(agent_argv("watch", [str(incoming)], extra=["--calibration", str(cal), "--settle-s", "0.2",
                                                                "--poll-s", "0.2"]),
                    log=workdir / "agent.log", env=env).start()
    try:
        for w in workers:
            wait_for(lambda w=w: worker_ready(w), timeout=120, what="worker ready")
        t0 = time.time()
        for i in range(n_sets):
            factory.write_set(incoming, f"load{i:04d}", seed=1000 + i)
            if interval_s > 0:
                time.sleep(interval_s)
        s = settings_for(env)
        jobs = JobStore(s.database.url)
        wait_for(lambda: sum(jobs.counts(campaign="c1").get(k, 0) for k in ("done", "failed")) == n_sets,
                 timeout=timeout_s, interval=0.5, what=f"{n_sets} sets finished\n{agent.output()[-1500:]}")
        sets = jobs.list_sets(campaign="c1")
        t_end = max(_ts(x.finished_at) for x in sets)
        store = open_store(s.store.url)
        frame_keys = set(store.list_keys("frames/"))
        expected_keys = {frame_key(hashlib.sha256(p.read_bytes()).hexdigest()) for p in incoming.glob("*.dng")}
        results = list(store.list_keys("results/extraction/"))
        box = Outbox(Path(env["PHASECAT_DATA_DIR"]) / "agent" / "outbox-rig-1.sqlite")
        frames = box.all_frames()
        by_set: dict[str, list] = {}
        for f in frames:
            by_set.setdefault(f.set_key, []).append(f)
        published = {o.frame_set_id: o for o in box.all_sets()}
        stored_at = {r["id"]: r["stored_at"] for r in box.db.execute("SELECT id, stored_at FROM frames")}
        pub_at = {r["frame_set_id"]: r["published_at"] for r in box.db.execute("SELECT frame_set_id, published_at FROM sets")}
        lat: dict[str, list[float]] = {k: [] for k in STAGES}
        for st in sets:
            o = published[st.frame_set_id]
            fs = by_set[o.set_key]
            first_seen = min(f.captured_at for f in fs)
            last_stored = max(float(stored_at[f.id]) for f in fs)
            lat["upload"].append(last_stored - first_seen)
            lat["publish"].append(float(pub_at[st.frame_set_id]) - last_stored)
            lat["dispatch"].append(_ts(st.started_at) - last_stored)
            lat["extract"].append(_ts(st.finished_at) - _ts(st.started_at))
            lat["end_to_end"].append(_ts(st.finished_at) - first_seen)
        dup = sum(max(0, f.uploads - 1) for f in frames)
        box.close()
        wall = t_end - t0
        return LoadReport(
            n_sets=n_sets, n_workers=n_workers, done=sum(x.state == "done" for x in sets),
            failed=sum(x.state == "failed" for x in sets), frames_stored=len(frame_keys & expected_keys),
            frames_expected=len(expected_keys), results=len(results), duplicate_uploads=dup + len(frame_keys - expected_keys),
            wall_s=wall, throughput_sets_per_min=60.0 * n_sets / wall, latency_s=lat,
        )
    finally:
        agent.stop()
        for w in workers:
            w.stop()
        s3.stop()
        redis.stop()
