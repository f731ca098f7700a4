"""Batch re-extraction of the archive: every stored frame set again, with new options or a new algorithm.

The archive is what the workers keep: each extraction's :class:`~phasecat.schemas.ExtractionRequest` under
``requests/extraction/<result key>.json`` next to its result.  :func:`reextract` takes the frame sets in
state ``done`` (of one campaign, or all; optionally only those finished since a date), builds for each the
same request with the new options, and computes its **content key** — the request's result key: the sorted
frame SHA-256s, the calibration's hash, the algorithm version and the extraction options.

* An item whose result for that key is already stored is **skipped without a task**: re-running an
  unchanged re-extraction sends nothing.
* Every other item is one ``phasecat.extract`` task under a deterministic task id, on a new frame set id
  ``<source>~rx-<key[:12]>`` tracked in the job tables like any other set.
* Per-item status lives in SQL (``pipeline_reextract_items``): planned → submitted → done | failed, or
  skipped.  A re-run resumes: finished items are skipped, items submitted by an earlier run that did not
  finish are submitted again (the task is idempotent: a duplicate finds the stored result), a failed item
  keeps its reason and never blocks the others.
* Two runs at once never send an item twice: a run takes an item with ``INSERT … ON CONFLICT DO NOTHING``
  (a new item) or a compare-and-swap on its state and submission count (an existing one), and only the
  run that took it sends its task.  An item planned or submitted by another run less than
  :data:`CLAIM_STALE_S` ago is reported as ``elsewhere`` ("already submitted by another run"), sends
  nothing, and is waited for with ``--wait``; older, its run is presumed gone and the item is sent again.
* The new result is published as a new catalogue version whose parent is the version it supersedes, with
  the reason (``algorithm extract-1.2.0 replaced extract-1.1.0``, ``method exact instead of inverse``).
  The superseded versions come from the catalogue service
  (:class:`~phasecat.services.catalogue.service.CatalogueService`: the database, or a server), never from
  its tables; the catalogue's lineage shows the link as a typed edge of kind ``reextracted``.

The frame set id of a re-extraction (``<source>~rx-<key[:12]>``, the job tables' format) is built and
parsed as a :class:`~phasecat.schemas.lineage.ReextractedSet`.
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any, TypedDict, Unpack

from sqlalchemy import DateTime, Integer, String, Text, func, select, update
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Mapped, Session, mapped_column, sessionmaker

from phasecat.schemas import Channel, EstimatorMethod, ExtractionOptions, ExtractionRequest, MsCorrection
from phasecat.schemas.lineage import RX_MARK, ReextractedSet

from . import metrics
from .catalogue.factory import local_catalogue
from .catalogue.service import CatalogueService, versions_by_channel
from .config import PhasecatSettings
from .jobs import TERMINAL, FrameSetStatus, JobStore, PipelineBase, SetColumns, State, now
from .keys import request_object_key, result_object_key
from .sql import get_engine
from .stores import ObjectStore
from .waiting import WaitProgress, wait_for_sets

log = logging.getLogger(__name__)

ITEM_STATES = ("planned", "submitted", "done", "skipped", "failed")
#: An item planned or submitted less than this long ago belongs to a run still going (two runs at once):
#: a new run reports it and sends nothing. Older, its run is presumed gone and its task is sent again (a
#: duplicate only finds the stored result). Sending one task takes well under a second; five minutes leave
#: a slow broker ample room.
CLAIM_STALE_S = 300.0


class ReextractItemRow(SetColumns, PipelineBase):
    __tablename__ = "pipeline_reextract_items"

    content_key: Mapped[str] = mapped_column(String(64), primary_key=True)
    source_frame_set_id: Mapped[str] = mapped_column(String(200), index=True)
    source_result_key: Mapped[str | None] = mapped_column(String(64), nullable=True)
    frame_set_id: Mapped[str] = mapped_column(String(250))
    why: Mapped[str | None] = mapped_column(Text, nullable=True)
    task_id: Mapped[str | None] = mapped_column(String(250), nullable=True)
    submissions: Mapped[int] = mapped_column(Integer, default=0)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=now)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=now)


class ItemStore:
    """The re-extraction items table (created on first use, next to the job tables)."""

    def __init__(self, database_url: str) -> None:
        self.engine = get_engine(database_url)
        PipelineBase.metadata.create_all(self.engine)
        self.sessions = sessionmaker(self.engine, expire_on_commit=False)

    @contextmanager
    def session(self) -> Iterator[Session]:
        with self.sessions() as s, s.begin():
            yield s

    def get(self, key: str) -> ReextractItemRow | None:
        with self.sessions() as s:
            return s.get(ReextractItemRow, key)

    def _insert(self, s: Session, key: str, fields: dict[str, Any]) -> bool:
        """Insert the row unless it exists (``INSERT … ON CONFLICT DO NOTHING``, SQLite and PostgreSQL):
        True if this call created it. Never an ``IntegrityError``: two runs may plan the same item at once."""
        t = now()
        values = {"submissions": 0, "created_at": t, "updated_at": t, **fields, "content_key": key}
        insert = pg_insert if self.engine.dialect.name == "postgresql" else sqlite_insert
        stmt = (insert(ReextractItemRow).values(**values).on_conflict_do_nothing(index_elements=["content_key"])
                .returning(ReextractItemRow.content_key))  # a row back: this call inserted (rowcount is -1 on psycopg)
        return s.connection().execute(stmt).first() is not None

    def upsert(self, key: str, **fields: Any) -> None:
        """Update the row, or insert it when there is none; race-free (never an ``IntegrityError``)."""
        with self.session() as s:
            changed = update(ReextractItemRow).where(ReextractItemRow.content_key == key).values(**fields,
                                                                                                 updated_at=now())
            if s.connection().execute(changed).rowcount == 0 and not self._insert(s, key, fields):
                s.connection().execute(changed)  # another run inserted it between the two statements

    def claim(self, key: str, *, seen: ReextractItemRow | None, **fields: Any) -> bool:
        """Take the item for this run (state ``planned``, one more submission): True if this run may send its
        task. A new item is inserted unless another run inserted it first; an existing one moves only from
        the state this run saw (compare and swap on state and submission count), so of two runs at once
        exactly one sends."""
        with self.session() as s:
            if seen is None:
                return self._insert(s, key, {**fields, "state": "planned", "submissions": 1})
            moved = s.connection().execute(
                update(ReextractItemRow)
                .where(ReextractItemRow.content_key == key, ReextractItemRow.state == seen.state,
                       ReextractItemRow.submissions == seen.submissions)
                .values(**fields, state="planned", submissions=seen.submissions + 1, updated_at=now()))
            return moved.rowcount == 1

    def counts(self) -> dict[str, int]:
        with self.sessions() as s:
            rows = s.execute(select(ReextractItemRow.state, func.count()).group_by(ReextractItemRow.state)).all()
        out = {st: 0 for st in ITEM_STATES}
        out.update({st: int(n) for st, n in rows})
        return out

    def all(self) -> list[ReextractItemRow]:
        with self.sessions() as s:
            return list(s.scalars(select(ReextractItemRow).order_by(ReextractItemRow.created_at)))


def items_collector(database_url: str) -> metrics.CallbackCollector:
    """``phasecat_reextract_items{state=total|done|skipped|failed|submitted}`` at scrape time."""

    def probe() -> dict[str, float]:
        c = ItemStore(database_url).counts()
        return {"total": float(sum(c.values())), **{k: float(v) for k, v in c.items() if k != "planned"}}

    return metrics.CallbackCollector("phasecat_reextract_items", "Re-extraction items by state", "state", probe)


@dataclass
class Item:
    source: str
    content_key: str | None
    frame_set_id: str | None
    action: str  # submit | skip | failed | resubmit | elsewhere (planned or sent by another run)
    reason: str | None = None
    why: str | None = None
    campaign: str | None = None
    medium: str | None = None
    rig_id: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if v is not None}


@dataclass
class ReextractReport:
    items: list[Item] = field(default_factory=list)
    submitted: int = 0
    skipped: int = 0
    failed: int = 0
    done: int = 0
    elsewhere: int = 0
    dry_run: bool = False
    wall_s: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        # a dry run sends nothing: what it would send is ``would_submit``, and ``submitted`` stays 0
        return {"items": len(self.items), "submitted": 0 if self.dry_run else self.submitted,
                "would_submit": self.submitted if self.dry_run else 0, "skipped": self.skipped,
                "failed": self.failed, "done": self.done, "elsewhere": self.elsewhere, "dry_run": self.dry_run, "wall_s": round(self.wall_s, 3),
                "detail": [i.as_dict() for i in self.items]}


def _why(old: ExtractionRequest, new: ExtractionRequest, old_algorithm: str | None, algorithm: str) -> str:
    parts = []
    if old_algorithm and old_algorithm != algorithm:
        parts.append(f"algorithm {algorithm} replaced {old_algorithm}")
    if new.options.method != old.options.method:
        parts.append(f"method {new.options.method.value} instead of {old.options.method.value}")
    if new.options.ms_correction != old.options.ms_correction:
        parts.append(f"ms-correction {new.options.ms_correction.value} instead of {old.options.ms_correction.value}")
    return "; ".join(parts) or f"re-extraction with {algorithm}"


def _source_algorithm(store: ObjectStore, result_key: str) -> str | None:
    try:
        data = store.get_json(result_object_key("extraction", result_key))
    except Exception:  # noqa: BLE001 - a result that cannot be read only loses the reason's detail
        return None
    return data.get("algorithm_version") if isinstance(data, dict) else None


def parent_versions_of(catalogue: CatalogueService | str, medium: str, result_key: str) -> dict[Channel, int]:
    """The catalogue versions published from the result ``result_key`` (per channel, the newest), asked of
    the catalogue service (a database URL: the local catalogue of that database)."""
    service = local_catalogue(catalogue) if isinstance(catalogue, str) else catalogue
    return versions_by_channel(service.result_versions(medium, result_key))


def plan_and_submit(
    settings: PhasecatSettings,
    *,
    store: ObjectStore,
    jobs: JobStore,
    send: Callable[[ExtractionRequest, str], None] | None,
    campaign: str | None = None,
    since: datetime | None = None,
    method: EstimatorMethod | None = None,
    ms_correction: MsCorrection | None = None,
    dry_run: bool = False,
    publish_status: str | None = None,
    catalogue: CatalogueService | None = None,
) -> ReextractReport:
    """Plan every item and submit what needs a task (``send(request, task_id)``); nothing when ``dry_run``.

    ``catalogue`` answers which versions each new one supersedes (default: the local catalogue of
    ``settings.database.url``, opened when the first item is submitted)."""
    from phasecat.pipelines.extract import ALGORITHM_VERSION

    t0 = time.perf_counter()
    items_db = None if dry_run else ItemStore(settings.database.url)
    report = ReextractReport(dry_run=dry_run)
    if campaign is not None and not jobs.counts(campaign=campaign):
        known = jobs.campaigns()
        shown = ", ".join(known[:20]) + (f", … ({len(known)} in all)" if len(known) > 20 else "")
        raise ValueError(f"--campaign {campaign!r}: no frame set of that campaign in the job tables "
                         f"({'campaigns: ' + shown if known else 'there are none yet'})")
    # a re-extraction's own set is never a source
    sources = [s for s in jobs.list_sets(campaign=campaign, states=[State.DONE])
               if ReextractedSet.parse(s.frame_set_id) is None]
    if since is not None:
        sources = [s for s in sources if s.finished_at is not None and _aware(s.finished_at) >= since]
    for src in sources:
        item = Item(source=src.frame_set_id, content_key=None, frame_set_id=None, action="failed",
                    campaign=src.campaign, medium=src.medium, rig_id=src.rig_id)
        report.items.append(item)
        old: ExtractionRequest | None = None
        if not src.result_key:
            item.reason = "the job tables name no result for this set"
        else:
            try:
                old = ExtractionRequest.model_validate(store.get_json(request_object_key(src.result_key)))
            except Exception as exc:  # noqa: BLE001 - missing or unreadable: recorded, the batch goes on
                item.reason = f"no archived request for result {src.result_key[:12]}…: {exc}"
        if old is None:
            report.failed += 1
            if items_db is not None:  # recorded under a key of its source: it has no content key
                items_db.upsert(hashlib.sha256(f"unplannable:{src.frame_set_id}".encode()).hexdigest(),
                                state="failed", reason=item.reason, **_row_fields(src, src.frame_set_id))
            continue
        source_key: str = src.result_key or ""
        options: ExtractionOptions = old.options.model_copy(update={
            **({"method": EstimatorMethod(method)} if method is not None else {}),
            **({"ms_correction": MsCorrection(ms_correction)} if ms_correction is not None else {}),
        })
        options = ExtractionOptions.model_validate(options.model_dump())
        new = old.model_copy(update={"options": options, "publish": True})
        key = new.result_key(ALGORITHM_VERSION)
        fsid = ReextractedSet.of(src.frame_set_id, key).frame_set_id
        item.content_key, item.frame_set_id = key, fsid
        job = jobs.get(fsid)
        # A stored result is finished unless a task of ours stored it and died before publishing it: then
        # the task runs again and only finishes the bookkeeping (publish, state done).
        unfinished = job is not None and job.state not in TERMINAL
        if key == src.result_key or (store.exists(result_object_key("extraction", key)) and not unfinished):
            item.action = "skip"
            report.skipped += 1
            if items_db is not None:
                row = items_db.get(key)
                if row is None or row.state not in ("done", "skipped"):
                    # its result exists: a task of an earlier run (or the original extraction) made it
                    items_db.upsert(key, state="done" if row is not None else "skipped",
                                    **_row_fields(src, fsid), why=row.why if row else None)
            continue
        row = items_db.get(key) if items_db is not None else None
        if row is not None and row.state == "failed":
            item.action, item.reason = "failed", row.reason
            report.failed += 1
            continue
        if job is not None and job.state == State.FAILED:
            item.action, item.reason = "failed", job.reason
            report.failed += 1
            if items_db is not None:
                items_db.upsert(key, state="failed", reason=job.reason, **_row_fields(src, fsid))
            continue
        why = _why(old, new, _source_algorithm(store, source_key), ALGORITHM_VERSION)
        item.why = why
        if row is not None and row.state in ("planned", "submitted") and not _stale(row):
            _elsewhere(item, row, report)
            continue
        item.action = "resubmit" if row is not None else "submit"
        if dry_run or send is None:
            report.submitted += 1
            continue
        if catalogue is None:
            catalogue = local_catalogue(settings.database.url)
        parents = parent_versions_of(catalogue, src.medium, source_key)
        request = new.model_copy(update={"frame_set_id": fsid, "reason": why, "parent_versions": parents or None,
                                         "publish_status": publish_status})
        task_id = f"reextract-{key}"
        assert items_db is not None
        if not items_db.claim(key, seen=row, why=why, task_id=task_id, **_row_fields(src, fsid)):
            _elsewhere(item, items_db.get(key), report)  # another run took it between our read and our claim
            continue
        jobs.ensure_set(fsid, campaign=src.campaign, medium=src.medium, rig_id=src.rig_id,
                        frames_expected=len(request.frames))
        jobs.advance(fsid, State.QUEUED)
        send(request, task_id)
        items_db.upsert(key, state="submitted")
        report.submitted += 1
    report.wall_s = time.perf_counter() - t0
    return report


def _stale(row: ReextractItemRow) -> bool:
    """Whether the run that planned or sent this item is presumed gone (its last move is older than
    :data:`CLAIM_STALE_S`), so that a new run may send the item's task again."""
    return (now() - _aware(row.updated_at)).total_seconds() > CLAIM_STALE_S


def _elsewhere(item: Item, row: ReextractItemRow | None, report: ReextractReport) -> None:
    state = row.state if row is not None else "planned"
    item.action, item.reason = "elsewhere", f"already {state} by another run (task {row.task_id if row else '?'})"
    report.elsewhere += 1


def _row_fields(src: Any, fsid: str) -> dict[str, Any]:
    return {"source_frame_set_id": src.frame_set_id, "source_result_key": src.result_key, "frame_set_id": fsid,
            "campaign": src.campaign, "medium": src.medium, "rig_id": src.rig_id}


def _aware(t: datetime) -> datetime:
    return t if t.tzinfo is not None else t.replace(tzinfo=UTC)


def wait_for_items(
    settings: PhasecatSettings,
    report: ReextractReport,
    *,
    jobs: JobStore,
    timeout_s: float = 3600.0,
    progress: WaitProgress = False,
    check: Callable[[], None] | None = None,
) -> ReextractReport:
    """Wait until every submitted item is done or failed; record each in the items table as it finishes."""
    pending = {i.frame_set_id: i for i in report.items
               if i.action in ("submit", "resubmit", "elsewhere") and i.content_key and i.frame_set_id}
    opened: list[ItemStore] = []  # opened on the first finished item, inside the wait's outage handling

    def finished(st: FrameSetStatus) -> None:
        item = pending[st.frame_set_id]
        assert item.content_key is not None
        if not opened:
            opened.append(ItemStore(settings.database.url))
        items_db = opened[0]
        if st.state == State.DONE:
            items_db.upsert(item.content_key, state="done")
            report.done += 1
        else:
            items_db.upsert(item.content_key, state="failed", reason=st.reason)
            item.action, item.reason = "failed", st.reason
            report.failed += 1

    try:
        wait_for_sets(jobs, list(pending), timeout_s=timeout_s, progress=progress, check=check, desc="re-extracting",
                      outage_horizon_s=settings.database.wait_outage_horizon_s,
                      on_finished=finished)
    except TimeoutError as exc:
        raise TimeoutError(f"re-extraction: {exc}") from None
    return report


def celery_sender(celery_app: Any) -> Callable[[ExtractionRequest, str], None]:
    from .worker.names import EXTRACT, Queue

    def send(request: ExtractionRequest, task_id: str) -> None:
        celery_app.send_task(EXTRACT, args=[request.model_dump(mode="json")], queue=Queue.EXTRACT, task_id=task_id)

    return send


class PlanOptions(TypedDict, total=False):
    """The choices of a re-extraction (the keyword arguments of :func:`plan_and_submit`)."""

    campaign: str | None
    since: datetime | None
    method: EstimatorMethod | None
    ms_correction: MsCorrection | None
    dry_run: bool
    publish_status: str | None
    catalogue: CatalogueService | None


def reextract(
    settings: PhasecatSettings,
    *,
    wait: bool = False,
    progress: WaitProgress = False,
    timeout_s: float = 3600.0,
    check: Callable[[], None] | None = None,
    **plan: Unpack[PlanOptions],
) -> ReextractReport:
    """Plan (``plan``: as :func:`plan_and_submit`), submit and (``wait``) follow a re-extraction of the
    archive (see the module doc)."""
    from .stores import open_store
    from .worker.app import client_app

    store = open_store(settings)
    jobs = JobStore(settings.database.url)
    dry_run = bool(plan.get("dry_run", False))
    send = None if dry_run else celery_sender(client_app(settings))
    report = plan_and_submit(settings, store=store, jobs=jobs, send=send, **plan)
    if wait and not dry_run:
        t0 = time.perf_counter()
        wait_for_items(settings, report, jobs=jobs, timeout_s=timeout_s, progress=progress, check=check)
        report.wall_s += time.perf_counter() - t0
    return report


__all__ = ["ITEM_STATES", "RX_MARK", "ItemStore", "PlanOptions", "ReextractItemRow", "ReextractReport", "items_collector",
           "parent_versions_of", "plan_and_submit", "reextract", "wait_for_items"]
