"""The Celery application a sender needs, and the configuration every app shares.

:func:`client_app` builds the app of a sender (capture-agent, ``status``, the embedded runner): the
configuration, no task code, so those commands never load the science; a worker's app adds its tasks
to it (:func:`~.registry.create_app`).  This module imports no task module, so it loads on its own.
Importing it builds nothing, creates no file and reads no environment; everything comes from the
:class:`PhasecatSettings` passed in.  The task and queue names are constants in :mod:`.names`.

Distributed: Redis broker and result backend.  Embedded: kombu's SQLAlchemy transport on a SQLite file
and a ``db+sqlite`` result backend — no server.  Reliability settings (docs/pipeline.md):

* JSON only, for messages and results;
* ``task_acks_late`` with ``task_reject_on_worker_lost``: a task whose worker process dies is requeued,
  not acked; a task that kills its worker every time is stopped by the delivery cap of
  :class:`~phasecat.services.worker.base.PipelineTask`;
* hard time limit < ``visibility_timeout``, set in the broker's *and* the result backend's options;
  on Redis every worker looks for messages unacknowledged past it every ``restore_interval_s(…)``
  seconds (kombu's default sweep, 10 s × a throttle of 10, would add up to 100 s to a redelivery), under
  a lock that expires after ``restore_mutex_expire_s(…)`` (kombu's default, 300 s, is what a lock left
  behind by a broken connection would add);
* ``worker_prefetch_multiplier = 1``: a long extraction does not hold a second message hostage;
* one queue per kind of work: ``extract``, ``photon``, ``render``.
"""

from __future__ import annotations

from typing import Any

from celery import Celery
from kombu import Exchange
from kombu import Queue as KombuQueue

from ..config import PhasecatSettings
from .names import ROUTES, Queue


def _transport_options(settings: PhasecatSettings) -> dict[str, Any]:
    broker = settings.broker.url
    if broker.startswith("sqla+"):
        # kombu hands the SQLAlchemy transport's options straight to create_engine(): engine options only
        # (its polling interval is set on the transport class in client_app)
        return {"connect_args": {"timeout": settings.database.sqlite_busy_timeout_s}}
    transport: dict[str, Any] = {"visibility_timeout": int(settings.broker.visibility_timeout_s)}
    if broker.startswith("filesystem"):
        transport["polling_interval"] = settings.broker.polling_interval_s
    if broker.startswith("redis"):
        # fail fast on a dead or silent connection so the caller's own retry/backoff takes over
        # (docs/reliability.md, "Timeouts"); AMQP's heartbeat has no Redis counterpart: the health check
        # pings a connection idle for longer than its interval before it is used again
        b = settings.broker
        transport.update(socket_timeout=b.socket_timeout_s, socket_connect_timeout=b.connect_timeout_s,
                         retry_on_timeout=False, health_check_interval=b.health_check_interval_s,
                         socket_keepalive=True,
                         # a killed worker's tasks looked for every visibility/10 s, not kombu's 100 s
                         unacked_restore_interval=restore_interval_s(b.visibility_timeout_s),
                         unacked_restore_throttle=1,
                         unacked_mutex_expire=restore_mutex_expire_s(b.visibility_timeout_s))
    return transport


def _result_backend_options(settings: PhasecatSettings) -> dict[str, Any]:
    """The result backend's timeouts (Redis), the same bounds as the broker's."""
    if not settings.broker.result_backend.startswith("redis"):
        return {}
    b = settings.broker
    return {"redis_socket_timeout": b.socket_timeout_s, "redis_socket_connect_timeout": b.connect_timeout_s,
            "redis_backend_health_check_interval": b.health_check_interval_s, "redis_retry_on_timeout": False,
            "redis_socket_keepalive": True}


def restore_interval_s(visibility_timeout_s: float) -> int:
    """Seconds between two sweeps for messages past the visibility timeout: a tenth of it, 1 to 10 s.
    A killed worker's task then runs again within ``visibility_timeout_s`` + this."""
    return int(min(10.0, max(1.0, visibility_timeout_s / 10.0)))


def restore_mutex_expire_s(visibility_timeout_s: float) -> int:
    """Expiry of the lock one sweep holds (kombu's default: 300 s).  A sweep takes milliseconds, but a lock
    taken over a connection that then broke (a partition healing after the client gave up: the retransmitted
    ``SET NX`` lands late) is never released and stops every worker's sweep until it expires; a quarter of
    the visibility timeout, 5 to 60 s, bounds that delay."""
    return int(min(60.0, max(5.0, visibility_timeout_s / 4.0)))


def celery_config(settings: PhasecatSettings) -> dict[str, Any]:
    """The Celery configuration for ``settings`` (a plain dict, easy to inspect and test)."""
    exchange = Exchange("phasecat", type="direct")
    w = settings.worker
    return {
        "broker_url": settings.broker.url,
        "result_backend": settings.broker.result_backend,
        "broker_transport_options": _transport_options(settings),
        # a silent result store: five reconnects, each bounded by the socket timeout (Celery's default is 20)
        "result_backend_transport_options": {"visibility_timeout": int(settings.broker.visibility_timeout_s),
                                             "retry_policy": {"max_retries": 5, "interval_start": 0,
                                                              "interval_step": 1, "interval_max": 1}},
        "broker_connection_retry_on_startup": True,
        "broker_connection_timeout": settings.broker.connect_timeout_s,
        # a send on a silent broker: three tries, each bounded by the socket timeout, then the error
        "task_publish_retry_policy": {"max_retries": 2, "interval_start": 0.2, "interval_step": 0.5,
                                      "interval_max": 1.0},
        "task_serializer": "json",
        "result_serializer": "json",
        "accept_content": ["json"],
        "result_accept_content": ["json"],
        "event_serializer": "json",
        "task_acks_late": True,
        "task_reject_on_worker_lost": True,
        "task_acks_on_failure_or_timeout": True,
        "task_time_limit": w.task_time_limit_s,
        "task_soft_time_limit": w.task_soft_time_limit_s,
        "task_track_started": True,
        "task_default_queue": Queue.EXTRACT.value,
        "task_queues": [KombuQueue(q.value, exchange, routing_key=q.value) for q in Queue],
        "task_default_exchange": "phasecat",
        "task_default_routing_key": Queue.EXTRACT.value,
        "task_routes": ROUTES,
        "task_create_missing_queues": False,
        "result_expires": 7 * 24 * 3600,
        "result_extended": True,
        "worker_prefetch_multiplier": 1,
        "worker_max_tasks_per_child": 200,
        "worker_hijack_root_logger": False,
        "worker_send_task_events": False,
        "worker_task_log_format": "[%(asctime)s: %(levelname)s/%(processName)s] %(task_name)s[%(task_id)s]: %(message)s",
        "broker_channel_error_retry": True,
        # on a broker blip let running tasks finish: they cannot ack, are redelivered, and find their result
        "worker_cancel_long_running_tasks_on_connection_loss": False,
        **_result_backend_options(settings),
        "database_engine_options": {"connect_args": {"timeout": settings.database.sqlite_busy_timeout_s}}
        if settings.broker.result_backend.startswith("db+sqlite")
        else {},
    }


def client_app(settings: PhasecatSettings) -> Celery:
    """An app that sends tasks by name and reads results (no task code loaded)."""
    settings.ensure_dirs()  # SQLite (broker, results) refuses to create a missing folder
    if settings.broker.url.startswith("sqla+"):
        from kombu.transport import sqlalchemy as kombu_sqla  # only the embedded mode needs this transport

        kombu_sqla.Transport.polling_interval = settings.broker.polling_interval_s
    app = Celery("phasecat", set_as_current=False)
    app.conf.update(celery_config(settings))
    app.conf.phasecat_settings = settings
    return app


def queue_lengths(app: Celery, queues: tuple[str, ...] = tuple(Queue)) -> dict[str, int]:
    """Messages waiting in each queue (not counting the ones a worker holds)."""
    out: dict[str, int] = {}
    with app.connection_for_read() as conn:
        channel = conn.default_channel
        for q in queues:
            try:
                out[str(q)] = int(channel.queue_declare(queue=str(q), passive=True).message_count)
            except Exception:  # a queue nobody declared yet holds nothing
                out[str(q)] = 0
                channel = conn.channel()
    return out
