"""The distributed topology of ``make up`` on namespace hosts: what the fault rig (``phasecat.testing.chaos``) runs.

Hosts on one bridge (10.213.0.0/24 by default):

========  ===========  =====================================================================
host      address      processes
========  ===========  =====================================================================
infra     .10          Redis, PostgreSQL (job tables and catalogue), versitygw, catalogue API
w1, w2    .21, .22     one ``phasecat worker --queues extract`` each
rig       .30          ``phasecat campaign run`` (the capture-agent path, its outbox on the rig)
obs       .5           nothing: the driver's own sockets (job tables, catalogue API) live here
========  ===========  =====================================================================

The processes are the same commands with the same ``PHASECAT_*`` settings as ``deploy/stack.py up``
(``make up``); only the addresses differ, and the task limits and visibility timeout come from the
rig's scale.  Every run keeps its files under one temporary folder; PostgreSQL's data folder and worker
w1's data folder (its ``TMPDIR`` too) are small tmpfs mounts, which the disk-full faults fill.
"""

from __future__ import annotations

import contextlib
import os
import pwd
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .netns import Network, entered
from .servers import Process, wait_for

HOSTS = {"obs": 5, "infra": 10, "w1": 21, "w2": 22, "rig": 30}
WORKERS = ("w1", "w2")
PORTS = {"redis": 6379, "postgres": 5432, "s3": 7070, "catalogue": 8080}
S3_ACCESS = "phasecat-chaos"
PG_TMPFS_MB = 192
SCRATCH_TMPFS_MB = 48


def _pg_bin(tool: str) -> str:
    from .catalogue import pg_ctl_path

    pg_ctl = pg_ctl_path()
    if pg_ctl is None:
        raise RuntimeError("PostgreSQL server binaries not found (/usr/lib/postgresql/*/bin)")
    return str(Path(pg_ctl).parent / tool)


def _binary(name: str) -> str:
    found = shutil.which(name) or (str(Path.home() / "go" / "bin" / name) if name == "versitygw" else None)
    if not found or not os.access(found, os.X_OK):
        raise RuntimeError(f"{name} not found on PATH")
    return found


@dataclass
class Limits:
    """Task limits and the broker's visibility timeout: hard limit < visibility timeout (services/config.py)."""

    visibility_timeout_s: float

    @property
    def time_limit_s(self) -> float:
        return round(self.visibility_timeout_s * 0.8, 1)

    @property
    def soft_time_limit_s(self) -> float:
        return round(self.visibility_timeout_s * 0.65, 1)


@dataclass
class Topology:
    limits: Limits
    net: Network = field(default_factory=lambda: Network(dict(HOSTS)))
    work: Path = field(init=False)
    procs: dict[str, Process] = field(default_factory=dict)
    secrets_: dict[str, str] = field(default_factory=lambda: {k: secrets.token_urlsafe(18) for k in
                                                               ("redis", "postgres", "s3", "api")})
    mounts: list[Path] = field(default_factory=list)
    redis_persistent: bool = True

    def __post_init__(self) -> None:
        # named after the run, so that a later run finds it when this one crashed (netns.remove_leftovers)
        self.work = Path(tempfile.gettempdir()) / f"{self.net.prefix}-{self.net.run_id}"
        self.work.mkdir(mode=0o755)

    # -- addresses and settings

    @property
    def infra(self) -> str:
        return self.net.address("infra")

    @property
    def token(self) -> str:
        return self.secrets_["api"]

    @property
    def catalogue_url(self) -> str:
        return f"http://{self.infra}:{PORTS['catalogue']}"

    @property
    def database_url(self) -> str:
        return f"postgresql://phasecat:{self.secrets_['postgres']}@{self.infra}:{PORTS['postgres']}/postgres"

    def env(self, data_dir: Path, **extra: str) -> dict[str, str]:
        """The ``PHASECAT_*`` variables of ``deploy/stack.py``'s ``environment()``, on the rig's addresses."""
        redis = f"redis://:{self.secrets_['redis']}@{self.infra}:{PORTS['redis']}"
        env = {k: v for k, v in os.environ.items() if not k.startswith("PHASECAT_") and k != "PROMETHEUS_MULTIPROC_DIR"}
        env.update({
            "PHASECAT_ENV": "development",
            "PHASECAT_DATA_DIR": str(data_dir),
            "PHASECAT_BROKER_URL": redis + "/0",
            "PHASECAT_RESULT_BACKEND": redis + "/1",
            "PHASECAT_STORE_URL": f"s3://{S3_ACCESS}:{self.secrets_['s3']}@{self.infra}:{PORTS['s3']}/phasecat?secure=false",
            "PHASECAT_DATABASE_URL": self.database_url,
            "PHASECAT_CATALOGUE_URL": self.catalogue_url,
            "PHASECAT_API_TOKENS": f"{self.token}:read,write",
            "PHASECAT_PUBLISH": "draft",
            # no render worker on the rig: previews would only pile up in the render queue
            "PHASECAT_RENDER_PREVIEWS": "false",
            "PHASECAT_VISIBILITY_TIMEOUT_S": f"{self.limits.visibility_timeout_s:g}",
            "PHASECAT_TASK_TIME_LIMIT_S": f"{self.limits.time_limit_s:g}",
            "PHASECAT_TASK_SOFT_TIME_LIMIT_S": f"{self.limits.soft_time_limit_s:g}",
            "PYTHONPATH": os.pathsep.join(p for p in (str(Path(__file__).resolve().parents[1]),
                                                      os.environ.get("PYTHONPATH", "")) if p),
            "PYTHONUNBUFFERED": "1",
        })
        env.update(extra)
        return env

    def host_env(self, host: str) -> dict[str, str]:
        data = self.work / host / "data"
        extra = {"TMPDIR": str(data / "tmp")} if host in WORKERS else {}
        return self.env(data, **extra)

    # -- processes

    def spawn(self, name: str, host: str, argv: list[str], env: dict[str, str] | None = None) -> Process:
        proc = Process(self.net.exec_argv(host, argv), log=self.work / "logs" / f"{name}.log",
                       env=env or self.host_env(host), cwd=self.work).start()
        self.procs[name] = proc
        return proc

    def cli(self, *args: str) -> list[str]:
        return [sys.executable, "-m", "phasecat.services.cli", *args]

    def run_cli(self, host: str, *args: str, timeout: float = 300,
                env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
        """``phasecat ARGS`` on ``host`` with that host's settings (and ``env`` on top)."""
        return subprocess.run(self.net.exec_argv(host, self.cli(*args)), env={**self.host_env(host), **(env or {})},
                              cwd=self.work, capture_output=True, text=True, timeout=timeout, check=False)

    def _tmpfs(self, path: Path, size_mb: int, owner: str | None = None) -> Path:
        path.mkdir(parents=True, exist_ok=True)
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_mb}m,mode=0755", "tmpfs", str(path)],
                       check=True, capture_output=True, timeout=30)
        self.mounts.append(path)
        if owner:
            u = pwd.getpwnam(owner)
            os.chown(path, u.pw_uid, u.pw_gid)
        return path

    # -- servers on infra

    def start_redis(self, *, persistent: bool | None = None) -> None:
        if persistent is not None:
            self.redis_persistent = persistent
        d = self.work / "infra" / "redis"
        d.mkdir(parents=True, exist_ok=True)
        persistence = ["--appendonly", "yes"] if self.redis_persistent else ["--appendonly", "no", "--save", ""]
        self.spawn("redis", "infra", [_binary("redis-server"), "--port", str(PORTS["redis"]), "--bind", self.infra,
                                      "--requirepass", self.secrets_["redis"], "--dir", str(d), *persistence])
        self.wait_port("redis")

    def redis_cli(self, *args: str) -> str:
        proc = subprocess.run(self.net.exec_argv("infra", [_binary("redis-cli"), "-h", self.infra, "-p",
                                                           str(PORTS["redis"]), "--no-auth-warning", "-a",
                                                           self.secrets_["redis"], *args]),
                              capture_output=True, text=True, timeout=30, check=True)
        return proc.stdout.strip()

    def start_s3(self) -> None:
        d = self.work / "infra" / "s3"
        d.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, ROOT_ACCESS_KEY=S3_ACCESS, ROOT_SECRET_KEY=self.secrets_["s3"])
        self.spawn("s3", "infra", [_binary("versitygw"), "--port", f"{self.infra}:{PORTS['s3']}", "posix", str(d)],
                   env=env)
        self.wait_port("s3")

    @property
    def pg_data(self) -> Path:
        return self.work / "infra" / "pg" / "data"

    def _pg(self, tool: str, *args: str) -> list[str]:
        return self.net.exec_argv("infra", ["runuser", "-u", "postgres", "--", _pg_bin(tool), *args])

    def start_postgres(self) -> None:
        base = self.pg_data.parent
        if not self.pg_data.exists():
            self._tmpfs(base, PG_TMPFS_MB, owner="postgres")
            pwfile = base / "pw"
            pwfile.write_text(self.secrets_["postgres"])
            u = pwd.getpwnam("postgres")
            os.chown(pwfile, u.pw_uid, u.pw_gid)
            subprocess.run(self._pg("initdb", "-D", str(self.pg_data), "-U", "phasecat", "--pwfile", str(pwfile),
                                    "-A", "scram-sha-256"), check=True, capture_output=True, timeout=120)
            pwfile.unlink()
            # initdb admits 127.0.0.1 only; the rig's hosts are on their subnet
            with open(self.pg_data / "pg_hba.conf", "a", encoding="utf-8") as fh:
                fh.write(f"host all all {self.net.subnet}.0/24 scram-sha-256\n")
        subprocess.run(self._pg("pg_ctl", "-D", str(self.pg_data), "-l", str(base / "postgresql.log"), "-w", "-t", "60",
                                "start", "-o", f"-p {PORTS['postgres']} -k {base} -c listen_addresses={self.infra}"),
                       check=True, capture_output=True, timeout=90)
        self.wait_port("postgres")

    def stop_postgres(self, mode: str = "fast") -> None:
        subprocess.run(self._pg("pg_ctl", "-D", str(self.pg_data), "-m", mode, "-w", "-t", "60", "stop"),
                       capture_output=True, timeout=90, check=False)

    def postgres_running(self) -> bool:
        proc = subprocess.run(self._pg("pg_ctl", "-D", str(self.pg_data), "status"), capture_output=True, timeout=30,
                              check=False)
        return proc.returncode == 0

    def start_catalogue(self) -> None:
        self.spawn("catalogue", "infra", self.cli("catalogue", "serve", "--host", self.infra, "--port",
                                                  str(PORTS["catalogue"])), env=self.host_env("infra"))
        proc = self.procs["catalogue"]

        def up() -> bool:
            if not proc.alive():
                raise RuntimeError(f"the catalogue server exited:\n{proc.output()[-2000:]}")
            return self.http_ok("/healthz")

        wait_for(up, timeout=90, what="the catalogue server")

    def start_worker(self, host: str) -> None:
        data = self.work / host / "data"
        if host == "w1" and data not in self.mounts:
            self._tmpfs(data, SCRATCH_TMPFS_MB)
        (data / "tmp").mkdir(parents=True, exist_ok=True)
        proc = self.spawn(f"worker-{host}", host, self.cli("worker", "--queues", "extract", "--concurrency", "1",
                                                           "--hostname", f"{host}@%h", "--loglevel", "INFO"))
        offset = len(proc.output())
        wait_for(lambda: _ready(proc, offset), timeout=180, what=f"worker {host} ready")

    def stop(self, name: str, sig: int = signal.SIGTERM) -> None:
        proc = self.procs.get(name)
        if proc is not None:
            proc.stop(sig)

    def wait_port(self, service: str, timeout: float = 90) -> None:
        import socket

        def open_() -> bool:
            with entered(self.net.ns("obs")), socket.socket() as s:
                s.settimeout(0.5)
                return s.connect_ex((self.infra, PORTS[service])) == 0

        wait_for(open_, timeout=timeout, interval=0.2, what=f"{service} on {self.infra}:{PORTS[service]}")

    def http_ok(self, path: str) -> bool:
        return bool(self.http_json(path, timeout=3) is not None)

    def http_json(self, path: str, timeout: float = 10) -> Any:
        import httpx

        with entered(self.net.ns("obs")):
            r = httpx.get(self.catalogue_url + path, headers={"Authorization": f"Bearer {self.token}"},
                          timeout=timeout)
        r.raise_for_status()
        return r.json()

    # -- the whole

    def up(self) -> Topology:
        self.net.up()
        self.start_redis()
        self.start_s3()
        self.start_postgres()
        self.start_catalogue()
        for w in WORKERS:
            self.start_worker(w)
        return self

    def down(self) -> None:
        for name in list(self.procs):
            with contextlib.suppress(Exception):
                self.procs[name].stop(timeout=10)
        with contextlib.suppress(Exception):
            if self.pg_data.exists():
                self.stop_postgres("immediate")
        self.net.down()
        for m in reversed(self.mounts):
            subprocess.run(["umount", "-l", str(m)], capture_output=True, timeout=30, check=False)
        self.mounts.clear()
        shutil.rmtree(self.work, ignore_errors=True)


def _ready(proc: Process, offset: int) -> bool:
    if not proc.alive():
        raise RuntimeError(f"worker exited:\n{proc.output()[-3000:]}")
    return "ready." in proc.output()[offset:]
