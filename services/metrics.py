"""Prometheus metrics of the capture-agent and the workers (``/metrics``).

Celery's prefork pool runs tasks in child processes, so the workers use
prometheus-client's **multiprocess mode**: ``PROMETHEUS_MULTIPROC_DIR`` must
name a fresh, empty folder *before* any metric is created
(:func:`~.metrics_dir.prepare_multiprocess_dir`, called by ``phasecat worker`` before it
imports this module); the parent serves the merged view.  Labels are small,
closed sets (task name, queue, outcome, failure reason, state): never a
frame, set or task id.

Task-duration buckets reach an hour, past any hard time limit (the default buckets stop at 10 s).
Importing this module reads no settings; only prometheus-client's own ``PROMETHEUS_MULTIPROC_DIR``
is read from the process environment, because that is how its multiprocess mode is switched on in
every pool process.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import prometheus_client
from prometheus_client import CollectorRegistry, Counter, Histogram, values
from prometheus_client.core import GaugeMetricFamily

from .metrics_dir import multiprocess_enabled

# A module imported before PROMETHEUS_MULTIPROC_DIR was set must not pin the
# single-process value class: re-evaluate it now that this module is loading.
values.ValueClass = values.get_value_class()

#: task wall time, s: fine below a minute, then up to an hour (the hard limit is below the visibility timeout)
TASK_BUCKETS = (0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0, 540.0, 600.0, 1200.0, 1800.0,
                3600.0, float("inf"))
UPLOAD_BUCKETS = (0.01, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 300.0, float("inf"))

# ---------------------------------------------------------------- agent

FRAMES_UPLOADED = Counter("phasecat_agent_frames_uploaded_total", "Frames written to the object store by the agent")
BYTES_UPLOADED = Counter("phasecat_agent_bytes_uploaded_total", "Bytes written to the object store by the agent")
FRAMES_ALREADY_STORED = Counter(
    "phasecat_agent_frames_already_stored_total", "Frames found already stored (a retried upload: nothing sent)"
)
UPLOAD_SECONDS = Histogram("phasecat_agent_upload_seconds", "Time to upload one frame", buckets=UPLOAD_BUCKETS)
UPLOAD_ERRORS = Counter("phasecat_agent_upload_errors_total", "Failed upload attempts", ["reason"])
SETS_PUBLISHED = Counter("phasecat_agent_frame_sets_published_total", "Frame sets published to the broker")
PUBLISH_ERRORS = Counter("phasecat_agent_publish_errors_total", "Failed publish attempts", ["reason"])

# ---------------------------------------------------------------- workers

TASK_SECONDS = Histogram(
    "phasecat_task_duration_seconds",
    "Wall time of one task run, up to the hard time limit",
    ["task", "outcome"],
    buckets=TASK_BUCKETS,
)
TASK_FAILURES = Counter("phasecat_task_failures_total", "Tasks ended as failed", ["task", "reason"])
TASK_RETRIES = Counter("phasecat_task_retries_total", "Transient errors retried", ["task"])
TASK_REDELIVERIES = Counter("phasecat_task_redeliveries_total", "Deliveries after the first (worker lost)", ["task"])
RESULTS_WRITTEN = Counter("phasecat_results_written_total", "Result objects created", ["kind"])
RESULTS_REUSED = Counter("phasecat_results_reused_total", "Tasks that found their result already stored", ["kind"])


class CallbackCollector:
    """Gauges computed at scrape time (queue lengths, outbox depth) — cheap queries, no ids."""

    def __init__(self, name: str, doc: str, label: str, probe: Callable[[], dict[str, float]]) -> None:
        self.name, self.doc, self.label, self.probe = name, doc, label, probe

    def collect(self) -> Iterable[GaugeMetricFamily]:
        family = GaugeMetricFamily(self.name, self.doc, labels=[self.label])
        try:
            for key, value in sorted(self.probe().items()):
                family.add_metric([key], float(value))
        except Exception:  # a broker that is down must not break the whole scrape
            pass
        yield family


def mark_process_dead(pid: int) -> None:
    if multiprocess_enabled():
        from prometheus_client import multiprocess

        multiprocess.mark_process_dead(pid)


def serve(port: int, *, host: str = "127.0.0.1", collectors: Iterable[Any] = ()) -> None:
    """Serve ``/metrics`` on ``host:port`` in a daemon thread (merged over processes in multiprocess mode)."""
    if multiprocess_enabled():
        from prometheus_client import multiprocess

        registry = CollectorRegistry()
        multiprocess.MultiProcessCollector(registry)
    else:
        registry = prometheus_client.REGISTRY
    try:
        prometheus_client.start_http_server(port, addr=host, registry=registry)
    except OSError as exc:  # in use, or not ours to bind: the caller's to fix, in one line (the CLI: exit 2)
        raise ValueError(f"--metrics-port {port}: cannot serve /metrics on {host}:{port} "
                         f"({exc.strerror or exc}); choose another port") from None
    for c in collectors:  # once the port is ours: a refused port leaves nothing registered
        registry.register(c)
