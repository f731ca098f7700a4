"""Reconciliation: where the job tables, the object store and the catalogue disagree, and the repair.

:func:`reconcile` compares the three records of the pipeline and returns a :class:`DoctorReport` with one
:class:`Problem` per disagreement (``phasecat doctor``; with ``repair`` each is repaired where it can be):

``orphan_result``
    a stored extraction result that the catalogue has no version of, while its frame set is not still
    being worked on (a worker stored it and died before publishing, and its task was lost); not looked
    for when ``PHASECAT_PUBLISH=off``.  Repair: the
    result is read back, validated and published (idempotent, as a worker would), its set marked ``done``.
``stuck_set``
    a set ``queued`` or ``extracting`` that nothing moved for longer than
    :attr:`~..config.PhasecatSettings.stale_after_s` (the visibility timeout plus the hard time limit: by
    then an unacknowledged task was redelivered and ran into its limit, and either moves the set): no live
    task holds it.  Repair: failed with kind ``transient`` and its archived request kept as the task
    message (the worker's, or for a set no worker took the capture-agent's), then requeued; a set with
    neither (queued before the agent kept its request) is reported with how to send it again.
``missing_result``
    a ``done`` set whose result object is gone from the store.  Repair: reopened (``done`` → ``failed``
    with its archived request) and requeued; the extraction runs again and the catalogue's idempotent
    publish finds the versions it already has.
``missing_frames``
    a catalogue version whose frames are gone from the store.  Reported only: nothing can bring the bytes
    back (capture again, or retract the version).
``unreadable_result``
    a stored result that does not parse as an :class:`ExtractionResult`.  Reported only.

The handles come in: the store, the job tables, the catalogue service and a task sender (``None``:
nothing is sent, sets are only failed with their message kept, so ``phasecat requeue --transient`` sends
them later).  Nothing here knows Celery or the command line.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from typing import Any

from phasecat.schemas import ExtractionResult

from ..catalogue.errors import CatalogueClientError, CatalogueError
from ..catalogue.service import CatalogueService
from ..config import PhasecatSettings
from ..jobs import FrameSetStatus, JobStore, State
from ..keys import queued_request_key, request_object_key
from ..requeue import TaskSender, requeue
from ..stores import NotFound, ObjectStore

log = logging.getLogger(__name__)

KINDS = ("orphan_result", "stuck_set", "missing_result", "missing_frames", "unreadable_result")
RESULT_PREFIX = "results/extraction/"


@dataclass
class Problem:
    """One disagreement: what, about which set/version/object, and what the repair did (or would do)."""

    kind: str
    subject: str
    detail: str
    repair: str | None = None  # what --repair does about it; None: nothing can
    repaired: bool = False
    repair_error: str | None = None

    def line(self) -> str:
        state = ("repaired" if self.repaired else f"not repaired: {self.repair_error}" if self.repair_error
                 else "--repair: " + self.repair if self.repair else "cannot be repaired")
        return f"{self.kind:<17} {self.subject}: {self.detail} ({state})"


@dataclass
class DoctorReport:
    problems: list[Problem] = field(default_factory=list)
    checked: dict[str, int] = field(default_factory=lambda: {"sets": 0, "results": 0, "versions": 0})
    repair: bool = False

    @property
    def unrepaired(self) -> list[Problem]:
        return [p for p in self.problems if not p.repaired]

    @property
    def healthy(self) -> bool:
        return not self.unrepaired

    def as_dict(self) -> dict[str, Any]:
        return {"healthy": self.healthy, "repair": self.repair, "checked": dict(self.checked),
                "problems": [asdict(p) for p in self.problems],
                "counts": {k: sum(p.kind == k for p in self.problems) for k in KINDS if
                           any(p.kind == k for p in self.problems)}}


@dataclass
class Handles:
    """What :func:`reconcile` reads and repairs through."""

    store: ObjectStore
    jobs: JobStore
    catalogue: CatalogueService
    send: TaskSender | None = None
    #: (task name, queue) of the extraction task a requeued set's archived request is sent as; the caller
    #: names it (use cases know no worker)
    extract_task: tuple[str, str] = ("", "")
    now: Callable[[], datetime] = lambda: datetime.now(UTC)


def _age_s(h: Handles, t: datetime | None) -> float:
    if t is None:
        return float("inf")
    return (h.now() - (t if t.tzinfo is not None else t.replace(tzinfo=UTC))).total_seconds()


def _published_keys(catalogue: CatalogueService, medium: str, result_key: str) -> bool:
    try:
        return bool(catalogue.result_versions(medium, result_key).versions)
    except (CatalogueError, CatalogueClientError):  # an unknown medium has no version of anything
        return False


def _archived_task(h: Handles, st: FrameSetStatus) -> tuple[str, str, str] | None:
    """The extract task that runs ``st`` again: the request a worker archived under its result key, or
    (a set no worker took: its message lost with a broker restarted without persistence) the one the
    capture-agent kept when it queued the set; None without either."""
    keys = ([request_object_key(st.result_key)] if st.result_key else []) + [queued_request_key(st.frame_set_id)]
    request = None
    for key in keys:
        try:
            request = h.store.get_json(key)
            break
        except NotFound:
            continue
    if not isinstance(request, dict):
        return None
    # identical requests share one archive: the message must name this set
    name, queue = h.extract_task
    if not name:
        return None
    return name, queue, json.dumps({**request, "frame_set_id": st.frame_set_id})


def _requeue(h: Handles, problem: Problem, frame_set_id: str) -> None:
    """Send the set's kept task (when there is a sender); the problem is repaired once it is queued."""
    if h.send is None:
        problem.repair_error = "no broker to send it through; `phasecat requeue --transient` sends it"
        return
    report = requeue(h.jobs, send=h.send, frame_set_ids=[frame_set_id])
    item = report.items[0]
    problem.repaired = item.action == "requeued"
    if not problem.repaired:
        problem.repair_error = item.reason


def _check_sets(settings: PhasecatSettings, h: Handles, repair: bool, report: DoctorReport) -> None:
    stale = settings.stale_after_s
    for st in h.jobs.list_sets(states=[State.QUEUED, State.EXTRACTING, State.DONE]):
        report.checked["sets"] += 1
        if st.state == State.DONE:
            _check_done(h, st, repair, report)
            continue
        age = _age_s(h, st.updated_at)
        if age <= stale:
            continue
        task = _archived_task(h, st)
        p = Problem("stuck_set", st.frame_set_id,
                    f"{st.state} for {age:.0f} s with no live task (bound {stale:.0f} s)",
                    repair="requeue its archived request" if task else None)
        report.problems.append(p)
        if task is None:
            # neither a worker's nor the agent's copy of its request: only its capture sends it again
            p.detail += "; no archived request: if its message was lost, run its capture again"
            continue
        if repair:
            h.jobs.fail(st.frame_set_id, f"doctor: {p.detail}; `phasecat requeue --transient` sends it again",
                        kind="transient", task=task)
            _requeue(h, p, st.frame_set_id)


def _check_done(h: Handles, st: FrameSetStatus, repair: bool, report: DoctorReport) -> None:
    if not st.result_object_key or h.store.exists(st.result_object_key):
        return
    task = _archived_task(h, st)
    p = Problem("missing_result", st.frame_set_id, f"done, but its result {st.result_object_key} is not in the store",
                repair="run its archived request again" if task else None)
    report.problems.append(p)
    if repair and task is not None:
        h.jobs.reopen(st.frame_set_id, f"doctor: result {st.result_object_key} missing from the store; run again",
                      kind="transient", task=task)
        _requeue(h, p, st.frame_set_id)


def _check_results(settings: PhasecatSettings, h: Handles, repair: bool, report: DoctorReport) -> None:
    if settings.worker.publish == "off":  # results are not meant for the catalogue here
        return
    for key in h.store.list_keys(RESULT_PREFIX):
        if not key.endswith(".json"):
            continue
        report.checked["results"] += 1
        try:
            result = ExtractionResult.model_validate_json(h.store.get_bytes(key))
        except NotFound:  # deleted while we listed
            continue
        except ValueError as exc:
            report.problems.append(Problem("unreadable_result", key, f"not an extraction result: {str(exc)[:200]}"))
            continue
        result_key = result.result_key or key.removeprefix(RESULT_PREFIX).removesuffix(".json")
        if result.medium is None or _published_keys(h.catalogue, result.medium, result_key):
            continue
        st = h.jobs.get(result.frame_set_id) if result.frame_set_id else None
        if st is not None and st.state not in (State.DONE, State.FAILED) and \
                _age_s(h, st.updated_at) <= settings.stale_after_s:
            continue  # a task is still on it: storing comes before publishing
        if st is not None and st.state == State.DONE and st.published is None:
            continue  # finished without publishing on purpose (publishing off, or a request not to)
        status = settings.worker.publish
        p = Problem("orphan_result", key, f"{result.medium} result of frame set {result.frame_set_id or '?'} "
                    "has no catalogue version", repair=f"publish it ({status})")
        report.problems.append(p)
        if repair:
            _publish_orphan(h, p, result, status, st)


def _publish_orphan(h: Handles, p: Problem, result: ExtractionResult, status: str,
                    st: FrameSetStatus | None) -> None:
    assert result.medium is not None
    try:
        out = h.catalogue.publish(result.medium, result, status=status)
    except (CatalogueError, CatalogueClientError, ValueError) as exc:
        p.repair_error = f"the catalogue refused it: {exc}"
        return
    published = f"{result.medium} {status}: " + ", ".join(f"{v.channel.value} v{v.version}" for v in out)
    if st is not None:
        if st.state == State.FAILED:  # its task died after storing the result: the set is done after all
            h.jobs.requeue(st.frame_set_id, reason="doctor: its stored result was published")
        h.jobs.advance(st.frame_set_id, State.DONE, result_key=result.result_key, published=published[:200])
    p.repaired = True
    log.warning("doctor published orphan result of %s: %s", result.frame_set_id, published)


def missing_objects(store: ObjectStore, keys: Iterable[str], cache: dict[str, bool] | None = None) -> set[str]:
    """The keys among ``keys`` that the store does not hold (answers cached in ``cache``)."""
    known = {} if cache is None else cache
    for k in keys:
        if k not in known:
            known[k] = store.exists(k)
    return {k for k in keys if not known[k]}


def _check_versions(h: Handles, report: DoctorReport) -> None:
    cache: dict[str, bool] = {}
    for medium in h.catalogue.list_media():
        for summary in medium.channels:
            channel = summary.channel
            for v in h.catalogue.history(medium.slug, channel):
                report.checked["versions"] += 1
                lineage = h.catalogue.lineage(medium.slug, channel, v.version)
                keys = [str(f["object_key"]) for f in lineage.frames if f.get("object_key")]
                gone = missing_objects(h.store, keys, cache)
                if gone:
                    report.problems.append(Problem(
                        "missing_frames", f"{medium.slug} {channel.value} v{v.version}",
                        f"{len(gone)} of {len(keys)} frame(s) gone from the store ({sorted(gone)[0]}"
                        f"{', …' if len(gone) > 1 else ''}); capture again or retract the version"))


def reconcile(settings: PhasecatSettings, handles: Handles, *, repair: bool = False) -> DoctorReport:
    """Every disagreement between the job tables, the store and the catalogue (see the module docstring);
    with ``repair`` each repairable one is repaired."""
    report = DoctorReport(repair=repair)
    _check_results(settings, handles, repair, report)
    _check_sets(settings, handles, repair, report)
    _check_versions(handles, report)
    return report


__all__ = ["KINDS", "DoctorReport", "Handles", "Problem", "missing_objects", "reconcile"]
