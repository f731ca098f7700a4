"""What every Phasecat task shares: :class:`PipelineTask` (retries, delivery cap, time limits, metrics,
log context) and what each error means for a task.  The use cases (:mod:`..usecases`) do the work and
raise :class:`~..usecases.errors.PermanentError` / :class:`~..usecases.errors.TransientError`; this
module decides what happens to a failure:

* :class:`PermanentError` (and invalid input: ``ValidationError``, ``ValueError``, a missing or corrupt
  frame): fail now with a readable reason, never retry;
* :func:`transient_errors` (store, broker or database unreachable): retry with exponential backoff
  (capped at ``worker.retry_backoff_max_s``) and jitter for as long as ``worker.transient_retry_horizon_s``
  from the first such failure, the reason shown by ``phasecat status`` meanwhile; past the horizon the set
  parks as ``failed (transient)`` with its task's message kept, and ``phasecat requeue --transient`` sends
  it again;
* a task delivered more than ``worker.max_deliveries`` times (its worker process died each time) fails
  with reason ``redelivery cap`` instead of running again;
* a retry that cannot be sent (the broker unreachable as well) returns the task to the broker instead of
  dropping it (Celery's own ``retry`` rejects it without requeue), so its set never stays ``extracting``;
* a task killed at its hard time limit (its pool process stuck past the soft limit, e.g. in a write to an
  unreachable database) is acknowledged by Celery: the worker's main process then records the set as
  ``failed (time_limit)`` with its message kept, so it never stays ``extracting`` and ``phasecat requeue``
  can send it again.
"""

from __future__ import annotations

import contextvars
import json
import logging
import os
import threading
import time
from typing import Any, cast

from billiard.exceptions import TimeLimitExceeded
from celery import Task
from celery.exceptions import Reject, Retry, SoftTimeLimitExceeded
from kombu.exceptions import OperationalError as KombuOperationalError
from pydantic import ValidationError
from sqlalchemy.exc import OperationalError as SQLOperationalError

from .. import metrics
from ..config import PhasecatSettings
from ..jobs import JobStore
from ..stores import ChecksumMismatch, NotFound, ObjectStore, StoreUnavailable, open_store
from ..usecases.errors import PermanentError, TransientError
from .names import ROUTES, Queue

logger = logging.getLogger("phasecat.services.worker")

#: the frame set a task works on, added to every log line of that task
current_frame_set: contextvars.ContextVar[str] = contextvars.ContextVar("current_frame_set", default="-")


#: the keyword argument a retried task carries: when its first transient failure happened (epoch s).
#: :meth:`PipelineTask.__call__` removes it before the task function runs.
TRANSIENT_SINCE = "_phasecat_transient_since"
#: failure category (metrics label) → the kind kept with a failed set (``failed (<kind>)`` in status)
FAILURE_KINDS = {"transient": "transient", "invalid_input": "permanent"}


class RedeliveryCapExceeded(Exception):
    """The task was delivered more often than ``PHASECAT_MAX_DELIVERIES``: its worker keeps dying."""


def transient_errors() -> tuple[type[BaseException], ...]:
    """The exceptions a task retries (everything else fails at once)."""
    return (TransientError, StoreUnavailable, KombuOperationalError, SQLOperationalError, ConnectionError,
            TimeoutError)


INVALID_INPUT: tuple[type[BaseException], ...] = (PermanentError, ValidationError, ValueError, NotFound,
                                                  ChecksumMismatch)


class FrameSetLogFilter(logging.Filter):
    """Prefix each log line of a task with ``[set <frame set id>]``."""

    def filter(self, record: logging.LogRecord) -> bool:
        fs = current_frame_set.get()
        if fs != "-" and not getattr(record, "_phasecat_tagged", False):
            record.msg = f"[set {fs}] {record.msg}"
            record._phasecat_tagged = True
        return True


logger.addFilter(FrameSetLogFilter())


def readable(exc: BaseException) -> str:
    """One line for a person: the first validation error's field, or the exception's text."""
    if isinstance(exc, ValidationError):
        errors = exc.errors()
        if not errors:
            return f"invalid message: {exc}"
        loc = ".".join(str(p) for p in errors[0]["loc"])
        return f"invalid message: {loc}: {errors[0]['msg']}"
    text = str(exc) or type(exc).__name__
    return text if isinstance(exc, (ValueError, PermanentError)) else f"{type(exc).__name__}: {text}"


def _jitter() -> float:
    return int.from_bytes(os.urandom(2), "big") / 65535.0


class _Resources:
    """The store and job tables of one worker process (rebuilt after a fork)."""

    pid = -1
    store: ObjectStore | None = None
    jobs: JobStore | None = None


class PipelineTask(Task):  # type: ignore[misc]  # celery ships no type information
    """Base of every Phasecat task.

    * **delivery cap**: each delivery of (task id, retry number) is counted in
      ``pipeline_task_deliveries`` before any work; past ``max_deliveries`` the task fails with reason
      ``redelivery cap`` instead of running (and killing its worker) again;
    * **retries**: only :func:`transient_errors`, exponential backoff with jitter, over
      ``transient_retry_horizon_s`` from the first transient failure; everything else fails at once;
    * **failures** end the frame set as ``failed`` with a readable reason and a kind (``transient``,
      ``permanent``, ``time_limit``, ``redelivery_cap``, ``internal``), keep the task's message for
      ``phasecat requeue``, and count
      ``phasecat_task_failures_total{task, reason}``;
    * **time limits** come from the app configuration (hard < visibility timeout).
    """

    abstract = True
    max_retries = None  # the retry horizon, not a count, ends the retries (see _retry_or_fail)
    typing = False  # a retry carries TRANSIENT_SINCE, which __call__ removes before the task function sees it
    acks_late = True
    reject_on_worker_lost = True
    _resources = _Resources()

    @property
    def settings(self) -> PhasecatSettings:
        return cast(PhasecatSettings, self.app.conf.phasecat_settings)

    def _process_resources(self) -> _Resources:
        res = PipelineTask._resources
        if res.pid != os.getpid():
            res.pid, res.store, res.jobs = os.getpid(), None, None
        return res

    @property
    def store(self) -> ObjectStore:
        res = self._process_resources()
        if res.store is None:
            res.store = open_store(self.settings)
        return res.store

    @property
    def jobs(self) -> JobStore:
        res = self._process_resources()
        if res.jobs is None:
            res.jobs = JobStore(self.settings.database.url)
        return res.jobs

    def frame_set_of(self, payload: Any) -> str | None:
        """The frame set a task's payload names (its first FrameCaptured for a list), or None."""
        if isinstance(payload, list) and payload:
            payload = payload[0]
        if isinstance(payload, dict):
            fs = payload.get("frame_set_id")
            return str(fs) if fs else None
        return None

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        since = kwargs.pop(TRANSIENT_SINCE, None)
        frame_set_id = self.frame_set_of(args[0] if args else None)
        token = current_frame_set.set(frame_set_id or "-")
        t0 = time.perf_counter()
        outcome = "error"
        try:
            self._count_delivery(frame_set_id)
            result = super().__call__(*args, **kwargs)
            outcome = "success"
            return result
        except (Retry, RedeliveryCapExceeded) as exc:
            outcome = "retry" if isinstance(exc, Retry) else "failed"
            raise
        except SoftTimeLimitExceeded:
            limit = self.settings.worker.task_soft_time_limit_s
            outcome = self._fail(frame_set_id, f"time limit: ran longer than {limit:g} s", "time_limit")
            raise
        except INVALID_INPUT as exc:
            outcome = self._fail(frame_set_id, readable(exc), "invalid_input")
            raise
        except transient_errors() as exc:
            outcome = "retry"  # unless _retry_or_fail gives up: then "failed" and the error stands
            outcome = self._retry_or_fail(frame_set_id, exc, since, kwargs)
            raise
        except Exception as exc:
            outcome = self._fail(frame_set_id, f"internal error: {readable(exc)}", "internal")
            raise
        finally:
            metrics.TASK_SECONDS.labels(self.name, outcome).observe(time.perf_counter() - t0)
            current_frame_set.reset(token)

    def on_failure(self, exc: BaseException, task_id: str, args: Any, kwargs: Any, einfo: Any) -> None:
        # Celery calls this in the worker's main process when the hard time limit killed the pool process
        if isinstance(exc, TimeLimitExceeded):
            frame_set_id = self.frame_set_of(args[0] if args else None)
            if frame_set_id:
                # a thread: the database may be what the killed process was waiting for
                threading.Thread(target=self._record_hard_limit, args=(frame_set_id, args[0]), daemon=True,
                                 name=f"hard-limit-{task_id}").start()
        super().on_failure(exc, task_id, args, kwargs, einfo)

    def _record_hard_limit(self, frame_set_id: str, payload: Any) -> None:
        limit = self.settings.worker.task_time_limit_s
        try:
            st = self.jobs.get(frame_set_id)
            if st is not None and st.state == "done":
                return
            queue = str(ROUTES.get(self.name, {}).get("queue", Queue.EXTRACT))  # the route send_task uses
            self.jobs.fail(frame_set_id, f"time limit: killed after {limit:g} s (hard limit)", kind="time_limit",
                           task=(self.name, queue, json.dumps(payload)))
            metrics.TASK_FAILURES.labels(self.name, "time_limit").inc()
            logger.error("[set %s] failed (time_limit): killed at the hard limit, %g s", frame_set_id, limit)
        except Exception:  # the failure stands in Celery's result; the status write is best effort
            logger.exception("could not record the hard time limit of %s", frame_set_id)

    def _count_delivery(self, frame_set_id: str | None) -> None:
        request_id = self.request.id
        if request_id is None or self.request.is_eager:
            return
        n = self.jobs.record_delivery(request_id, int(self.request.retries or 0), self.name)
        if n > 1:
            metrics.TASK_REDELIVERIES.labels(self.name).inc()
            logger.warning("delivery %d of task %s (its worker was lost before)", n, request_id)
        cap = self.settings.worker.max_deliveries
        if n > cap:
            reason = (f"redelivery cap: delivered {n} times, each time its worker process died "
                      f"(limit PHASECAT_MAX_DELIVERIES = {cap})")
            self._fail(frame_set_id, reason, "redelivery_cap")
            raise RedeliveryCapExceeded(reason)

    def _retry_or_fail(self, frame_set_id: str | None, exc: BaseException, since: Any,
                       kwargs: dict[str, Any]) -> str:
        """Raise celery's Retry (backoff with jitter) while within the retry horizon, or park the set as
        ``failed (transient)``; returns the outcome label."""
        w = self.settings.worker
        retries = int(self.request.retries or 0)
        first = float(since) if isinstance(since, (int, float)) else time.time()
        elapsed = max(0.0, time.time() - first)
        left = w.transient_retry_horizon_s - elapsed
        if self.request.is_eager or left <= 0:
            reason = (f"gave up after {retries} retries over {elapsed:.0f} s (PHASECAT_TRANSIENT_RETRY_HORIZON_S = "
                      f"{w.transient_retry_horizon_s:g}): {readable(exc)}; `phasecat requeue --transient` runs it again")
            return self._fail(frame_set_id, reason, "transient")
        metrics.TASK_RETRIES.labels(self.name).inc()
        # exponential from 1 s, capped, with jitter; the last retry lands at the horizon, not beyond it
        countdown = min(left, min(w.retry_backoff_max_s, 2.0 ** min(retries, 30)) * (0.5 + _jitter()))
        if frame_set_id:
            self._note(frame_set_id, reason=(f"retrying in {countdown:.0f} s (retry {retries + 1}, transient, gives up "
                                             f"in {left:.0f} s): {readable(exc)}"))
        try:
            raise self.retry(exc=exc, countdown=countdown, kwargs={**kwargs, TRANSIENT_SINCE: first}) from exc
        except Reject as rejected:
            # Celery drops the task (Reject, requeue=False) when it cannot send the retry — the broker is
            # unreachable too; hand the message back instead: requeued, or redelivered after the
            # visibility timeout when even the reject cannot reach the broker
            logger.warning("could not send the retry (%s); the task goes back to the broker", rejected.reason)
            raise Reject(rejected.reason, requeue=True) from exc

    def _fail(self, frame_set_id: str | None, reason: str, category: str) -> str:
        metrics.TASK_FAILURES.labels(self.name, category).inc()
        logger.error("failed (%s): %s", category, reason)
        if frame_set_id:
            try:
                self.jobs.fail(frame_set_id, reason, kind=FAILURE_KINDS.get(category, category),
                               task=self._parked_message())
            except Exception:  # the failure itself is what matters; the status write is best effort
                logger.exception("could not record the failure of %s", frame_set_id)
        return "failed"

    def _parked_message(self) -> tuple[str, str, str] | None:
        """(task name, queue, JSON of the first argument) of the task failing now, for ``phasecat requeue``."""
        args = self.request.args or ()
        if not args:
            return None
        queue = str((self.request.delivery_info or {}).get("routing_key") or "extract")
        try:
            return self.name, queue, json.dumps(args[0])
        except (TypeError, ValueError):  # not JSON (an eager call with objects): nothing to send again
            return None

    def _note(self, frame_set_id: str, *, reason: str) -> None:
        try:
            self.jobs.note(frame_set_id, reason=reason)
        except Exception:  # informational only
            logger.warning("could not update the status of %s", frame_set_id, exc_info=True)
