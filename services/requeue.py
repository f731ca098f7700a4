"""Send parked frame sets to the workers again: ``phasecat requeue [--campaign C] [--transient] [SET_ID…]``.

A task that fails keeps its message next to its set (``pipeline_failures``, :meth:`JobStore.fail`), with
the failure's kind: ``transient`` when the store, broker or database stayed unreachable past
``PHASECAT_TRANSIENT_RETRY_HORIZON_S``; ``permanent`` for invalid input (a corrupt RAW, invalid physics),
which fails the same way every time; ``time_limit``, ``redelivery_cap`` or ``internal`` otherwise.
:func:`requeue` moves each chosen set from ``failed`` back to ``queued`` and sends its kept messages again
through the broker — the same ``send_task`` path as the agent and ``phasecat reextract``, so it works
alike in the embedded and the distributed mode.  Results are idempotent (a re-run finds a stored
result and only finishes the bookkeeping).

Which sets: the named ``SET_ID``\\ s, or every failed set (of ``campaign``); ``transient_only`` keeps only
the ``transient`` ones, so a corrupt frame is never retried by ``--transient``.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from .config import PhasecatSettings
from .jobs import JobStore, State

log = logging.getLogger(__name__)

#: sends one task: (task name, its first argument, queue)
TaskSender = Callable[[str, Any, str], None]


@dataclass
class RequeueItem:
    frame_set_id: str
    action: str  # "requeued", "would requeue", "skipped"
    kind: str | None = None
    tasks: list[str] = field(default_factory=list)
    reason: str | None = None


@dataclass
class RequeueReport:
    items: list[RequeueItem] = field(default_factory=list)

    @property
    def requeued(self) -> list[str]:
        return [i.frame_set_id for i in self.items if i.action == "requeued"]

    def as_dict(self) -> dict[str, Any]:
        return {"requeued": len(self.requeued), "items": [asdict(i) for i in self.items]}


def task_sender(celery_app: Any) -> TaskSender:
    """``send(task name, first argument, queue)`` through ``celery_app`` (a new task id each time)."""

    def send(name: str, payload: Any, queue: str) -> None:
        celery_app.send_task(name, args=[payload], queue=queue)

    return send


def _chosen(jobs: JobStore, campaign: str | None, frame_set_ids: Sequence[str]) -> list[tuple[str, State | None]]:
    if frame_set_ids:
        return [(i, st.state if (st := jobs.get(i)) is not None else None) for i in frame_set_ids]
    return [(s.frame_set_id, s.state) for s in jobs.list_sets(campaign=campaign, states=[State.FAILED])]


def requeue(
    jobs: JobStore,
    *,
    send: TaskSender | None,
    campaign: str | None = None,
    transient_only: bool = False,
    frame_set_ids: Sequence[str] = (),
    dry_run: bool = False,
) -> RequeueReport:
    """Move the chosen failed sets back to ``queued`` and send their kept tasks again (see the module doc).

    A set that is not failed, has no kept message, or (``transient_only``) failed for a permanent cause is
    reported as skipped with the reason.  When sending fails (the broker is down) the set is failed again
    with the same kind and message, so a later requeue still finds it, and the error is raised.
    """
    report = RequeueReport()
    kinds = jobs.failure_kinds()
    for fsid, state in _chosen(jobs, campaign, frame_set_ids):
        kind = kinds.get(fsid)
        item = RequeueItem(fsid, "skipped", kind)
        report.items.append(item)
        parked = jobs.parked(fsid)
        item.tasks = [p.task_name for p in parked]
        if state is None:
            item.reason = "no such frame set"
        elif state != State.FAILED:
            item.reason = f"not failed (state {state})"
        elif transient_only and kind != "transient":
            item.reason = f"failed for a {kind or 'recorded'} cause, not a transient one"
        elif not parked:
            item.reason = "no task message was kept for this set (it failed before this version kept them)"
        elif dry_run or send is None:
            item.action = "would requeue"
        else:
            if not jobs.requeue(fsid, reason=f"requeued after a {kind} failure"):
                item.reason = "its state changed meanwhile"
                continue
            try:
                for p in parked:
                    send(p.task_name, json.loads(p.payload), p.queue)
            except Exception as exc:
                for p in parked:  # keep it requeue-able: the same kind and messages
                    jobs.fail(fsid, f"requeue could not send its tasks: {exc}", kind=p.kind,
                              task=(p.task_name, p.queue, p.payload))
                raise
            item.action = "requeued"
            log.info("frame set %s requeued (%s)", fsid, ", ".join(item.tasks))
    return report


def requeue_with_settings(settings: PhasecatSettings, **options: Any) -> RequeueReport:
    """:func:`requeue` on ``settings``' job tables, sending through its broker."""
    from .worker.app import client_app

    dry_run = bool(options.get("dry_run"))
    send = None if dry_run else task_sender(client_app(settings))
    return requeue(JobStore(settings.database.url), send=send, **options)


__all__ = ["RequeueItem", "RequeueReport", "TaskSender", "requeue", "requeue_with_settings", "task_sender"]
