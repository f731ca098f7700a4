"""``reextract --wait --json`` rides out a PostgreSQL outage: the test's own server stopped for some seconds
(``pg_ctl stop``, then ``pg_ctl start`` on the same data directory) while an item is being extracted.

The command says "database unreachable, retrying…" on stderr, keeps waiting, and ends exit 0 with its
JSON once the database is back and the worker (which retries the same outage on its own) has finished.
Past ``PHASECAT_WAIT_OUTAGE_HORIZON_S`` it gives up in one line instead (the unit of :class:`OutageRider`).
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from phasecat.services.jobs import JobStore, State
from phasecat.services.waiting import OutageRider
from phasecat.testing.catalogue import PG_BIN_GLOB, create_database, pg_ctl_path, postgres_server
from phasecat.testing.servers import pipeline_env, settings_for, wait_for
from tests.support.campaign_data import write_campaign
from tests.support.prereq import require

pytestmark = [pytest.mark.integration, pytest.mark.slow]


class Postgres:
    """Stops and starts the test's own PostgreSQL server on its data directory, with its own options."""

    def __init__(self, host: str, port: int) -> None:
        import psycopg

        with psycopg.connect(host=host, port=port, user="postgres", dbname="postgres", autocommit=True) as conn:
            row = conn.execute("SHOW data_directory").fetchone()
        assert row is not None
        self.datadir = Path(str(row[0]))
        argv = shlex.split((self.datadir / "postmaster.opts").read_text())
        self.options = shlex.join(a for a in argv[1:])
        self.pg_ctl = str(pg_ctl_path())

    def _run(self, *argv: str) -> None:
        prefix = ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []
        subprocess.run([*prefix, self.pg_ctl, *argv], check=True, capture_output=True, timeout=120)

    def stop(self) -> None:
        self._run("stop", "-D", str(self.datadir), "-m", "fast", "-w")

    def start(self) -> None:
        self._run("start", "-D", str(self.datadir), "-o", self.options, "-w", "-l",
                  str(self.datadir.parent / "restart.log"))


@pytest.fixture
def pg() -> Iterator[tuple[Postgres, str]]:
    require(pg_ctl_path() is not None, f"PostgreSQL server binaries not found ({PG_BIN_GLOB}/pg_ctl)")
    with postgres_server() as (host, port):
        yield Postgres(host, port), create_database(host, port, "t_" + uuid.uuid4().hex[:12])


def _cli(env: dict[str, str], *argv: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "phasecat.services.cli", *argv], env=env, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.timeout(900)
def test_reextract_wait_rides_out_a_postgresql_restart(tmp_path: Path, pg: tuple[Postgres, str]) -> None:
    server, url = pg
    hold = tmp_path / "hold"
    env = pipeline_env(data_dir=tmp_path / "data", extra={
        "PHASECAT_DATABASE_URL": url, "PHASECAT_PUBLISH": "published", "PHASECAT_RENDER_PREVIEWS": "false",
        "PHASECAT_RETRY_BACKOFF_MAX_S": "2", "PHASECAT_DATABASE_CONNECT_TIMEOUT_S": "2",
        "PHASECAT_TEST_HOLD_FILE": str(hold)})
    manifest = write_campaign(tmp_path / "campaign", campaign="pg-out")
    run = _cli(env, "campaign", "run", str(manifest), "--wait", "--json", "--timeout-s", "600")
    assert run.returncode == 0, run.stderr[-3000:]
    assert set(json.loads(run.stdout)["states"].values()) == {"done"}

    jobs = JobStore(settings_for(env).database.url)
    hold.touch()  # the first item waits in extracting until the database is gone
    rx = subprocess.Popen([sys.executable, "-m", "phasecat.services.cli", "reextract", "--campaign", "pg-out",
                           "--method", "exact", "--wait", "--json", "--timeout-s", "600"], env=env,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: jobs.list_sets(campaign="pg-out", states=[State.EXTRACTING]), timeout=300,
                 what="a re-extraction item in extracting")
        server.stop()
        hold.unlink()
        time.sleep(8)  # the outage: the waiting command and the worker both find no database
        server.start()
        out, err = rx.communicate(timeout=600)
    finally:
        if rx.poll() is None:
            rx.kill()
    assert rx.returncode == 0, err[-3000:]
    assert "database unreachable, retrying" in err, err[-3000:]
    report = json.loads(out)
    assert (report["items"], report["submitted"], report["done"], report["failed"]) == (3, 3, 3, 0), report


def test_past_the_horizon_the_wait_gives_up_in_one_line() -> None:
    lines: list[str] = []
    rider = OutageRider(0.0, say=lines.append)
    from sqlalchemy.exc import OperationalError

    exc = OperationalError("SELECT 1", {}, ConnectionRefusedError("connection refused"))
    assert rider.failed(exc) > 0  # the first failure: a status line, a pause
    assert len(lines) == 1 and lines[0].startswith("database unreachable, retrying…"), lines
    time.sleep(0.01)
    with pytest.raises(TimeoutError) as err:
        rider.failed(exc)
    text = str(err.value)
    assert "\n" not in text and "PHASECAT_WAIT_OUTAGE_HORIZON_S" in text and "database" in text, text
