"""The distributed topology as processes: Redis, versitygw, PostgreSQL, the catalogue server, two workers
and the capture-agent path of ``phasecat campaign run``.

A small campaign goes through it; then the archive is re-extracted with a new option while one worker
is killed mid-batch (SIGKILL while it extracts an item).  Running ``phasecat reextract`` again resumes:
every item ends done exactly once (one stored result and one catalogue version per item and channel),
the new versions are linked to their parents with the reason, and the catalogue's lineage endpoint
returns the frames behind them.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from phasecat.testing.catalogue import PG_BIN_GLOB, create_database, pg_ctl_path, postgres_server
from phasecat.testing.servers import (
    Process,
    RedisServer,
    VersityGW,
    free_port,
    http_get,
    pipeline_env,
    port_open,
    settings_for,
    wait_for,
    worker,
    worker_ready,
)
from tests.conftest import require, require_binary
from tests.support.campaign_data import write_campaign

pytestmark = [pytest.mark.integration, pytest.mark.slow]


@pytest.fixture
def pg_database() -> Iterator[str]:
    require(pg_ctl_path() is not None, f"PostgreSQL server binaries not found ({PG_BIN_GLOB}/pg_ctl)")
    with postgres_server() as (host, port):
        yield create_database(host, port, "t_" + uuid.uuid4().hex[:12])


def _parent_of(pid: int) -> int | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat.rsplit(")", 1)[1].split()[1])


def cli(env: dict[str, str], *args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "phasecat.services.cli", *args], env=env, capture_output=True,
                          text=True, timeout=timeout, check=False)


def test_campaign_and_reextraction_on_the_distributed_topology(tmp_path: Path, pg_database: str) -> None:
    redis = RedisServer(require_binary("redis-server"), tmp_path / "redis").start()
    s3 = VersityGW(require_binary("versitygw"), tmp_path / "s3").start()
    env = pipeline_env(
        data_dir=tmp_path / "data", broker_url=redis.url, result_backend=redis.url.replace("/0", "/1"),
        store_url=s3.url(),
        extra={"PHASECAT_DATABASE_URL": pg_database, "PHASECAT_PUBLISH": "published",
               "PHASECAT_RENDER_PREVIEWS": "false",
               # a killed worker's task comes back quickly (the limits must stay below the visibility timeout)
               "PHASECAT_TASK_SOFT_TIME_LIMIT_S": "40", "PHASECAT_TASK_TIME_LIMIT_S": "50",
               "PHASECAT_VISIBILITY_TIMEOUT_S": "60", "PHASECAT_API_TOKENS": "tok:read,write"},
    )
    port = free_port()
    catalogue = Process([sys.executable, "-m", "phasecat.services.cli", "catalogue", "serve", "--host", "127.0.0.1",
                         "--port", str(port)], log=tmp_path / "catalogue.log", env=env).start()
    workers = [worker(env, tmp_path / f"worker{i}.log", queues="extract,photon", concurrency=1,
                      extra_args=["--hostname", f"w{i}@%h"]) for i in range(2)]
    try:
        for w in workers:
            wait_for(lambda w=w: worker_ready(w), timeout=120, what="worker ready")
        wait_for(lambda: port_open(port), timeout=60, what="catalogue server")
        manifest = write_campaign(tmp_path / "campaign", campaign="dist-campaign", sets_per_rig=2)
        run = cli(env, "campaign", "run", str(manifest), "--wait", "--no-worker", "--json", "--timeout-s", "600")
        assert run.returncode == 0, run.stderr[-3000:]
        states = json.loads(run.stdout)["states"]
        assert len(states) == 6 and set(states.values()) == {"done"}, states

        # Re-extract with a new option; kill the first worker that starts an item.
        rx = subprocess.Popen([sys.executable, "-m", "phasecat.services.cli", "reextract", "--campaign",
                               "dist-campaign", "--method", "exact", "--json"], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
        out, err = rx.communicate(timeout=300)
        assert rx.returncode == 0, err[-3000:]
        first = json.loads(out)
        assert (first["items"], first["submitted"], first["skipped"], first["failed"]) == (6, 6, 0, 0), first

        from phasecat.services.jobs import JobStore, State

        jobs = JobStore(settings_for(env).database.url)

        def extracting() -> tuple[Process, int] | None:
            """The worker process (and its pool child) running a re-extraction item now."""
            for st in jobs.list_sets(campaign="dist-campaign", states=[State.EXTRACTING]):
                if "~rx-" in st.frame_set_id and st.worker_pid:
                    for w in workers:
                        if _parent_of(st.worker_pid) == w.pid:
                            return w, st.worker_pid
            return None

        victim, child = wait_for(extracting, timeout=120, interval=0.05, what="a worker extracting an item")
        os.kill(victim.pid, signal.SIGKILL)
        try:
            os.kill(child, signal.SIGKILL)
        except ProcessLookupError:
            pass
        victim.stop()
        # resume: finished items are skipped; the items the killed worker held were sent by the first run a
        # moment ago, so they count as that run's (``elsewhere``, waited for: their tasks are redelivered)
        resumed = cli(env, "reextract", "--campaign", "dist-campaign", "--method", "exact", "--wait", "--json",
                      "--no-worker", "--timeout-s", "600")
        assert resumed.returncode == 0, resumed.stderr[-3000:]
        again = json.loads(resumed.stdout)
        assert again["failed"] == 0 and again["submitted"] + again["skipped"] + again["elsewhere"] == 6, again

        # a third run of the unchanged re-extraction submits nothing
        third = json.loads(cli(env, "reextract", "--campaign", "dist-campaign", "--method", "exact", "--json").stdout)
        assert (third["submitted"], third["skipped"]) == (0, 6), third

        # every item exactly once: 6 per-set versions, then 6 re-extracted versions (G only), no duplicates
        base = f"http://127.0.0.1:{port}/api/v1/media/hg-test/phase-functions/G"
        history = json.loads(http_get(f"{base}/versions?limit=100&status=all"))["items"]
        numbers = sorted(v["version"] for v in history)
        assert numbers == list(range(1, 13)), numbers
        lineages = [json.loads(http_get(f"{base}/versions/{n}/lineage")) for n in range(7, 13)]
        sources = set()
        for lin in lineages:
            assert lin["method"] == "exact" and lin["reason"] == "method exact instead of inverse", lin
            assert lin["parents"] and 1 <= lin["parents"][0]["version"] <= 6
            assert lin["parents"][0]["method"] == "inverse"
            assert len(lin["frames"]) == 2 and all(f["object_key"] and f["sha256"] for f in lin["frames"])
            assert lin["calibration_sha256"] and lin["campaign"] == "dist-campaign"
            sources.add(lin["frame_set_id"].split("~rx-")[0])
        assert len(sources) == 6  # one re-extraction per original frame set
    finally:
        for w in workers:
            w.stop()
        catalogue.stop()
        s3.stop()
        redis.stop()
