"""Real servers and processes for the pipeline's integration and system tests (and bench/bench_pipeline.py).

Everything listens on 127.0.0.1 on a free port and lives in a temporary folder.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
ACCESS_KEY = "phasecat-test"
SECRET_KEY = "phasecat-test-secret-0123456789"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for(cond: Callable[[], Any], *, timeout: float, interval: float = 0.1, what: str = "condition") -> Any:
    deadline = time.monotonic() + timeout
    last_exc: BaseException | None = None
    while time.monotonic() < deadline:
        try:
            value = cond()
            if value:
                return value
        except Exception as exc:  # the thing may not be up yet
            last_exc = exc
        time.sleep(interval)
    raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}" + (f" (last error: {last_exc})" if last_exc else ""))


def port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


class Process:
    """A child process with its output in a log file; stopped on exit."""

    def __init__(self, argv: list[str], *, log: Path, env: dict[str, str] | None = None, cwd: Path | None = None,
                 file_size_limit: int | None = None) -> None:
        self.argv, self.log_path, self.env, self.cwd = argv, log, env, cwd
        self.file_size_limit = file_size_limit
        self.proc: subprocess.Popen[bytes] | None = None

    def _limits(self) -> None:
        import resource

        if self.file_size_limit is not None:  # writes past it fail with EFBIG, as on a full disk
            resource.setrlimit(resource.RLIMIT_FSIZE, (self.file_size_limit, self.file_size_limit))

    def start(self) -> Process:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        fh = open(self.log_path, "ab")
        self.proc = subprocess.Popen(self.argv, stdout=fh, stderr=subprocess.STDOUT, env=self.env,
                                     cwd=self.cwd or ROOT, start_new_session=True,
                                     preexec_fn=self._limits if self.file_size_limit else None)
        fh.close()
        return self

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 20.0) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                # only this process group: the worker and the pool processes it forked
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)
        return self.proc.returncode

    def kill(self) -> None:
        self.stop(signal.SIGKILL, timeout=10)

    def output(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except FileNotFoundError:
            return ""


class _LocalServer:
    """A server process on a 127.0.0.1 port: stopped, it has released the port."""

    name = "server"
    port: int
    process: Process | None

    def stop(self) -> None:
        if self.process is not None:
            self.process.stop()
            wait_for(lambda: not port_open(self.port), timeout=10, what=f"{self.name} to stop")


class RedisServer(_LocalServer):
    name = "redis"

    def __init__(self, binary: str, workdir: Path, port: int | None = None) -> None:
        self.binary, self.workdir = binary, workdir
        self.port = port or free_port()
        self.process: Process | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> RedisServer:
        self.workdir.mkdir(parents=True, exist_ok=True)
        argv = [self.binary, "--port", str(self.port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no",
                "--dir", str(self.workdir), "--protected-mode", "no"]
        self.process = Process(argv, log=self.workdir / "redis.log").start()
        wait_for(lambda: port_open(self.port), timeout=20, what=f"redis on port {self.port}")
        return self


class VersityGW(_LocalServer):
    name = "versitygw"

    def __init__(self, binary: str, workdir: Path, port: int | None = None) -> None:
        self.binary, self.workdir = binary, workdir
        self.port = port or free_port()
        self.data = workdir / "data"
        self.process: Process | None = None

    def url(self, bucket: str = "phasecat") -> str:
        return f"s3://{ACCESS_KEY}:{SECRET_KEY}@127.0.0.1:{self.port}/{bucket}?secure=false"

    def start(self) -> VersityGW:
        self.data.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, ROOT_ACCESS_KEY=ACCESS_KEY, ROOT_SECRET_KEY=SECRET_KEY)
        argv = [self.binary, "--port", f"127.0.0.1:{self.port}", "posix", str(self.data)]
        self.process = Process(argv, log=self.workdir / "versitygw.log", env=env).start()
        wait_for(lambda: port_open(self.port), timeout=30, what=f"versitygw on port {self.port}")
        return self


def pipeline_env(*, data_dir: Path, broker_url: str = "", result_backend: str = "", store_url: str = "",
                 extra: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a worker or agent subprocess (everything explicit; nothing from the caller's PHASECAT_*)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PHASECAT_") and k != "PROMETHEUS_MULTIPROC_DIR"}
    env.update(
        PHASECAT_DATA_DIR=str(data_dir),
        PHASECAT_BROKER_URL=broker_url,
        PHASECAT_RESULT_BACKEND=result_backend,
        PHASECAT_STORE_URL=store_url,
        PHASECAT_DATABASE_URL=f"sqlite:///{data_dir}/catalogue.sqlite",
        PHASECAT_PUBLISH="off",
        PHASECAT_TASK_SOFT_TIME_LIMIT_S="100",
        PHASECAT_TASK_TIME_LIMIT_S="120",
        PHASECAT_VISIBILITY_TIMEOUT_S="300",
        PHASECAT_MAX_DELIVERIES="3",
        PHASECAT_EXTRA_TASK_MODULES="phasecat.testing.faults",
        # this checkout (its tests package too), then whatever makes `import phasecat` load it (kept)
        PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p),
        PYTHONUNBUFFERED="1",
    )
    if extra:
        env.update(extra)
    return env


def worker(env: dict[str, str], log: Path, *, queues: str = "extract", concurrency: int = 1,
           extra_args: list[str] | None = None) -> Process:
    argv = [sys.executable, "-m", "phasecat.services.cli", "worker", "--queues", queues, "--concurrency", str(concurrency),
            "--loglevel", "INFO", *(extra_args or [])]
    return Process(argv, log=log, env=env).start()


def agent_argv(action: str, target: list[str], *, rig: str = "rig-1", campaign: str = "c1", medium: str = "test-milk",
               depth_mm: float = 20.0, pitch_mm: float = 0.2, extra: list[str] | None = None) -> list[str]:
    return [sys.executable, "-m", "phasecat.services.cli", "capture-agent", action, *target, "--rig", rig, "--campaign",
            campaign, "--medium", medium, "--depth-mm", str(depth_mm), "--pixel-pitch-mm", str(pitch_mm),
            "--method", "exact", "--retry-max-s", "1", *(extra or [])]


@contextlib.contextmanager
def running(*procs: Process) -> Iterator[None]:
    try:
        yield
    finally:
        for p in procs:
            p.stop()


def worker_ready(p: Process) -> bool:
    if not p.alive():
        raise RuntimeError(f"worker exited:\n{p.output()[-3000:]}")
    return "ready." in p.output()


def settings_for(env: dict[str, str]) -> Any:
    """The PhasecatSettings a subprocess started with ``env`` sees."""
    from phasecat.services.config import PhasecatSettings

    return PhasecatSettings.from_environ(env)


def http_get(url: str, timeout: float = 5.0) -> str:
    import urllib.request

    with urllib.request.urlopen(url, timeout=timeout) as resp:
        return resp.read().decode("utf-8")
