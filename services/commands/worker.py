"""``phasecat worker --queues extract,photon,render [--concurrency N]``: a Celery worker.

Prometheus multiprocess mode is set up *before* Celery or the metrics are
imported (a fresh ``PROMETHEUS_MULTIPROC_DIR`` per run); ``--metrics-port``
serves the merged ``/metrics`` of all pool processes plus the queue lengths.
``--drain`` exits once the worker's queues are empty and nothing is running
(for ``make demo`` and batch jobs).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import threading
import time
from typing import Any

from ..metrics_dir import prepare_multiprocess_dir
from ._argtypes import port

log = logging.getLogger(__name__)


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("worker", help="run a pipeline worker (Celery)",
                              description="Run a Celery worker consuming the given queues.")
    p.add_argument("--queues", default="extract,photon,render", help="comma-separated: extract, photon, render")
    p.add_argument("--concurrency", type=int, default=None, help="pool processes (default: CPU count)")
    p.add_argument("--pool", default="prefork", choices=["prefork", "solo", "threads"],
                   help="Celery execution pool (solo: one task at a time in this process)")
    p.add_argument("--hostname", default=None, help="worker node name (default phasecat-QUEUES@HOST-PID)")
    p.add_argument("--loglevel", default="INFO", help="Celery log level: DEBUG, INFO, WARNING, ERROR")
    p.add_argument("--metrics-port", type=port, help="serve Prometheus /metrics on HOST:PORT")
    p.add_argument("--metrics-host", default="127.0.0.1", help="address of the Prometheus /metrics endpoint")
    p.add_argument("--drain", "--once", dest="drain", action="store_true",
                   help="exit once the queues are empty and no task is running")
    p.add_argument("--drain-idle-s", type=float, default=3.0, help="idle time before --drain exits, s")
    p.add_argument("--max-tasks-per-child", type=int, default=None,
                   help="replace a pool process after this many tasks (default: never)")
    p.set_defaults(func=run)


def parse_queues(text: str) -> list[str]:
    # lazy: the settings: slow to import, not needed for --help
    from ..config import QUEUES

    queues = [q.strip() for q in text.split(",") if q.strip()]
    bad = [q for q in queues if q not in QUEUES]
    if bad or not queues:
        raise ValueError(f"--queues must be a comma-separated subset of {','.join(QUEUES)}, got {text!r}")
    return queues


def _drain_monitor(app: Any, queues: list[str], idle_s: float) -> None:
    # lazy: Celery (optional extras, not in the core install)
    from celery.worker import state

    from ..worker.app import queue_lengths

    idle_since: float | None = None
    while True:
        time.sleep(0.5)
        try:
            waiting = sum(queue_lengths(app, tuple(queues)).values())
        except Exception:
            waiting = 1  # broker unreachable: not idle
        busy = len(state.active_requests) + len(state.reserved_requests)
        if waiting == 0 and busy == 0:
            idle_since = idle_since or time.monotonic()
            if time.monotonic() - idle_since >= idle_s:
                log.warning("drain: queues %s empty and nothing running; shutting down", ",".join(queues))
                os.kill(os.getpid(), signal.SIGTERM)
                return
        else:
            idle_since = None


def run(args: argparse.Namespace) -> int:
    # lazy: the settings: slow to import, not needed for --help
    from ..config import get_settings

    queues = parse_queues(args.queues)
    settings = get_settings().with_worker(queues=tuple(queues))
    if args.pool == "prefork":
        prepare_multiprocess_dir(settings.paths.metrics_dir)

    # after the multiprocess set-up: importing the tasks creates the metrics
    # lazy: Celery, prometheus_client (optional extras, not in the core install)
    from celery import signals

    from .. import metrics
    from ..health import dependency_collector
    from ..worker.app import queue_lengths
    from ..worker.recovery import restore_unacked
    from ..worker.registry import create_app, install_process_hooks

    app = create_app(settings)
    install_process_hooks(app)
    recovered = restore_unacked(app)  # embedded broker: what a killed worker held runs again
    if recovered.restored:
        log.warning("%d task(s) of a worker that died are queued again", recovered.restored)
    if args.metrics_port:
        collector = metrics.CallbackCollector(
            "phasecat_queue_length", "Messages waiting in a broker queue", "queue",
            lambda: {q: float(n) for q, n in queue_lengths(app).items()},
        )
        metrics.serve(args.metrics_port, host=args.metrics_host,
                      collectors=[collector, dependency_collector(settings, app)])
    if args.drain:
        def _start(**_: Any) -> None:
            threading.Thread(target=_drain_monitor, args=(app, queues, args.drain_idle_s), daemon=True,
                             name="phasecat-drain").start()

        signals.worker_ready.connect(_start, weak=False)
    if settings.worker.doctor_interval_s > 0 and "extract" in queues:
        from ..doctor import DoctorTimer  # `doctor --repair` on a timer of this main process

        def _doctor(**_: Any) -> None:
            DoctorTimer(settings, settings.worker.doctor_interval_s).start()

        signals.worker_ready.connect(_doctor, weak=False)
    hostname = args.hostname or f"phasecat-{'-'.join(queues)}@{socket.gethostname()}-{os.getpid()}"
    argv = ["worker", "-Q", ",".join(queues), "-P", args.pool, "-l", args.loglevel, "-n", hostname,
            "--without-gossip", "--without-mingle", "--without-heartbeat"]
    if args.concurrency:
        argv += ["-c", str(args.concurrency)]
    if args.max_tasks_per_child:
        argv += ["--max-tasks-per-child", str(args.max_tasks_per_child)]
    app.worker_main(argv)
    return 0
