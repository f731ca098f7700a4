"""Job tracking: each frame set's state, its frames and each task's deliveries, in SQL.

Tables are prefixed ``pipeline_`` and live in ``PHASECAT_DATABASE_URL`` next to
the catalogue's (whose Alembic environment ignores them); they are created with
``metadata.create_all``. States move forward only::

    captured → uploaded → queued → extracting → done
                                             ↘ failed (with a readable reason and a kind)

so a late or duplicated message (a re-published set, a ``FrameCaptured``
arriving after its extraction started) never moves a set backwards; ``done``
and ``failed`` are final — except through :meth:`JobStore.requeue`, the one way back: a failed set whose
task payload was kept (``pipeline_failures``: the kind of the failure — ``transient`` for a store, broker
or database that stayed unreachable past the retry horizon, ``permanent`` for invalid input, or
``time_limit``, ``redelivery_cap``, ``internal`` — and each failed task's message) returns to ``queued``
and its tasks are sent again (``phasecat requeue``).

Deliveries are counted per (task id, retry number): the Redis transport sets
no ``redelivered`` flag, so this table is how a task that kills its worker is
recognised on its next delivery and failed instead of looping (docs/pipeline.md, "What the workers
guarantee").
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from enum import StrEnum
from typing import TYPE_CHECKING, Any

from sqlalchemy import (
    DateTime,
    Engine,
    Integer,
    String,
    Text,
    delete,
    func,
    select,
    update,
)
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column

from .sql import get_engine

if TYPE_CHECKING:
    from .config import PhasecatSettings


class State(StrEnum):
    """The state of a frame set; the values are what the tables and ``status`` show."""

    CAPTURED = "captured"
    UPLOADED = "uploaded"
    QUEUED = "queued"
    EXTRACTING = "extracting"
    DONE = "done"
    FAILED = "failed"


STATES: tuple[State, ...] = tuple(State)
RANK: dict[State, int] = {
    State.CAPTURED: 0, State.UPLOADED: 1, State.QUEUED: 2, State.EXTRACTING: 3, State.DONE: 4, State.FAILED: 4,
}
TERMINAL = frozenset({State.DONE, State.FAILED})
#: the timestamp column each state stamps when first entered
STAMP: dict[State, str] = {
    State.CAPTURED: "captured_at",
    State.UPLOADED: "uploaded_at",
    State.QUEUED: "queued_at",
    State.EXTRACTING: "started_at",
    State.DONE: "finished_at",
    State.FAILED: "finished_at",
}
MAX_REASON = 2000


def now() -> datetime:
    return datetime.now(UTC)


class PipelineBase(DeclarativeBase):
    pass


class SetColumns:
    """What every row about a frame set carries: its campaign, medium, rig, state and reason."""

    campaign: Mapped[str] = mapped_column(String(200), index=True)
    medium: Mapped[str] = mapped_column(String(64))
    rig_id: Mapped[str | None] = mapped_column(String(100), nullable=True)
    state: Mapped[str] = mapped_column(String(16), index=True)
    reason: Mapped[str | None] = mapped_column(Text, nullable=True)


class FrameSetRow(SetColumns, PipelineBase):
    __tablename__ = "pipeline_frame_sets"

    frame_set_id: Mapped[str] = mapped_column(String(200), primary_key=True)
    frames_expected: Mapped[int] = mapped_column(Integer, default=0)
    frames_uploaded: Mapped[int] = mapped_column(Integer, default=0)
    result_key: Mapped[str | None] = mapped_column(String(64), nullable=True)
    result_object_key: Mapped[str | None] = mapped_column(String(300), nullable=True)
    published: Mapped[str | None] = mapped_column(String(200), nullable=True)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    worker: Mapped[str | None] = mapped_column(String(200), nullable=True)
    worker_pid: Mapped[int | None] = mapped_column(Integer, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=now)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=now)
    captured_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    uploaded_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    queued_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)


class FrameRow(PipelineBase):
    __tablename__ = "pipeline_frames"

    frame_set_id: Mapped[str] = mapped_column(String(200), primary_key=True)
    sha256: Mapped[str] = mapped_column(String(64), primary_key=True)
    object_key: Mapped[str] = mapped_column(String(300))
    filename: Mapped[str | None] = mapped_column(String(500), nullable=True)
    size_bytes: Mapped[int] = mapped_column(Integer, default=0)
    recorded_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=now)


class DeliveryRow(PipelineBase):
    __tablename__ = "pipeline_task_deliveries"

    delivery_id: Mapped[str] = mapped_column(String(200), primary_key=True)  # "<task id>:<retry number>"
    task_name: Mapped[str] = mapped_column(String(200))
    deliveries: Mapped[int] = mapped_column(Integer, default=0)
    first_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=now)
    last_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=now)


class FailureRow(PipelineBase):
    """The kind of a set's failure and the message of each task that failed it (sent again on requeue)."""

    __tablename__ = "pipeline_failures"

    frame_set_id: Mapped[str] = mapped_column(String(200), primary_key=True)
    task_name: Mapped[str] = mapped_column(String(200), primary_key=True)
    kind: Mapped[str] = mapped_column(String(32), index=True)
    queue: Mapped[str] = mapped_column(String(64))
    payload: Mapped[str] = mapped_column(Text)  # the task's first argument, JSON
    failed_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=now)


@dataclass(frozen=True)
class ParkedTask:
    """A failed task that :meth:`JobStore.requeue` can send again."""

    frame_set_id: str
    task_name: str
    kind: str
    queue: str
    payload: str


@dataclass(frozen=True)
class FrameSetStatus:
    frame_set_id: str
    campaign: str
    medium: str
    rig_id: str | None
    state: State
    reason: str | None
    frames_expected: int
    frames_uploaded: int
    result_key: str | None
    result_object_key: str | None
    published: str | None
    attempts: int
    worker: str | None
    worker_pid: int | None
    created_at: datetime
    updated_at: datetime
    captured_at: datetime | None
    uploaded_at: datetime | None
    queued_at: datetime | None
    started_at: datetime | None
    finished_at: datetime | None

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            out[name] = value.isoformat() if isinstance(value, datetime) else value
        return out


_created: set[str] = set()


def _engine(url: str) -> Engine:
    engine = get_engine(url)
    if url not in _created:
        PipelineBase.metadata.create_all(engine)
        _created.add(url)
    return engine


class JobStore:
    """Reads and writes the ``pipeline_*`` tables of one database."""

    def __init__(self, database_url: str) -> None:
        self.url = database_url
        self.engine = _engine(database_url)

    @contextmanager
    def session(self) -> Iterator[Session]:
        with Session(self.engine, expire_on_commit=False) as s:
            with s.begin():
                yield s

    # -- frame sets

    def ensure_set(
        self,
        frame_set_id: str,
        *,
        campaign: str,
        medium: str,
        rig_id: str | None = None,
        frames_expected: int = 0,
    ) -> None:
        """Create the set in state ``captured`` unless it exists (idempotent)."""
        try:
            self._ensure_set(frame_set_id, campaign=campaign, medium=medium, rig_id=rig_id, frames_expected=frames_expected)
        except IntegrityError:
            pass  # a concurrent creator won the race; that is the same set

    def _ensure_set(self, frame_set_id: str, *, campaign: str, medium: str, rig_id: str | None, frames_expected: int) -> None:
        with self.session() as s:
            if s.get(FrameSetRow, frame_set_id) is not None:
                if frames_expected:
                    s.execute(
                        update(FrameSetRow)
                        .where(FrameSetRow.frame_set_id == frame_set_id, FrameSetRow.frames_expected < frames_expected)
                        .values(frames_expected=frames_expected)
                    )
                return
            t = now()
            s.add(
                FrameSetRow(
                    frame_set_id=frame_set_id,
                    campaign=campaign,
                    medium=medium,
                    rig_id=rig_id,
                    state=State.CAPTURED.value,
                    frames_expected=frames_expected,
                    frames_uploaded=0,
                    attempts=0,
                    created_at=t,
                    updated_at=t,
                    captured_at=t,
                )
            )

    def record_frame(
        self, frame_set_id: str, *, sha256: str, object_key: str, filename: str | None, size_bytes: int
    ) -> None:
        """Remember one uploaded frame of a set and count it (idempotent per (set, sha256))."""
        try:
            with self.session() as s:
                if s.get(FrameRow, (frame_set_id, sha256)) is not None:
                    return
                s.add(
                    FrameRow(
                        frame_set_id=frame_set_id,
                        sha256=sha256,
                        object_key=object_key,
                        filename=filename,
                        size_bytes=size_bytes,
                        recorded_at=now(),
                    )
                )
                s.flush()
                count = s.scalar(select(func.count()).select_from(FrameRow).where(FrameRow.frame_set_id == frame_set_id))
                s.execute(update(FrameSetRow).where(FrameSetRow.frame_set_id == frame_set_id).values(frames_uploaded=count))
        except IntegrityError:
            return

    def advance(self, frame_set_id: str, state: State | str, /, *, reason: str | None = None, **fields: Any) -> bool:
        """Move a set to ``state`` unless it is already there or further; True if it moved.

        ``extracting`` may be re-entered (a redelivery); ``done`` and ``failed`` are final.
        """
        try:
            state = State(state)
        except ValueError:
            raise ValueError(f"state must be one of {', '.join(STATES)}, got {state!r}") from None
        with self.session() as s:
            row = s.get(FrameSetRow, frame_set_id, with_for_update=True)
            return row is not None and _advance_row(row, state, reason, fields)

    def record_captured(
        self, frame_set_id: str, *, campaign: str, medium: str, rig_id: str | None, frames_expected: int,
        frames: Sequence[tuple[str, str, str | None, int]],
    ) -> None:
        """FrameCaptured messages of one set, in one transaction: the set, its frames (sha256, object key,
        file name, size), the count, and ``uploaded`` once all are in. Idempotent."""
        for _ in range(3):
            try:
                with self.session() as s:
                    row = _locked_set(s, frame_set_id, campaign, medium, rig_id, frames_expected)
                    row.frames_expected = max(row.frames_expected or 0, frames_expected)
                    for sha256, object_key, filename, size_bytes in frames:
                        if s.get(FrameRow, (frame_set_id, sha256)) is None:
                            s.add(FrameRow(frame_set_id=frame_set_id, sha256=sha256, object_key=object_key,
                                           filename=filename, size_bytes=size_bytes, recorded_at=now()))
                    s.flush()
                    count = int(s.scalar(select(func.count()).select_from(FrameRow)
                                         .where(FrameRow.frame_set_id == frame_set_id)) or 0)
                    row.frames_uploaded = count
                    if count >= row.frames_expected:
                        _advance_row(row, State.UPLOADED, None, {})
                return
            except IntegrityError:
                continue  # a concurrent message created the set or the frame first; go again

    def begin_extraction(
        self, frame_set_id: str, *, campaign: str, medium: str, rig_id: str | None, frames_expected: int,
        **fields: Any,
    ) -> FrameSetStatus:
        """Create the set if needed and enter ``extracting`` (attempts + 1); returns the state *before*."""
        for _ in range(3):
            try:
                with self.session() as s:
                    row = _locked_set(s, frame_set_id, campaign, medium, rig_id, frames_expected)
                    before = _status(row)
                    if _advance_row(row, State.EXTRACTING, None, fields):
                        row.attempts = (row.attempts or 0) + 1
                    return before
            except IntegrityError:
                continue
        raise RuntimeError(f"could not record the start of {frame_set_id}")

    def note(self, frame_set_id: str, /, **fields: Any) -> None:
        """Update informational fields (reason, worker, attempts…) without changing the state."""
        if "reason" in fields and fields["reason"] is not None:
            fields["reason"] = str(fields["reason"])[:MAX_REASON]
        with self.session() as s:
            s.execute(update(FrameSetRow).where(FrameSetRow.frame_set_id == frame_set_id).values(updated_at=now(), **fields))

    def fail(self, frame_set_id: str, reason: str, *, kind: str | None = None,
             task: tuple[str, str, str] | None = None) -> bool:
        """End the set ``failed`` with ``reason``; with ``kind`` the failure's kind is kept, and with ``task``
        (task name, queue, JSON payload) the message that ``requeue`` sends again. True if the set moved."""
        moved = self.advance(frame_set_id, State.FAILED, reason=reason)
        if kind is not None:
            with self.session() as s:
                name, queue, payload = task or ("", "", "")
                row = s.get(FailureRow, (frame_set_id, name), with_for_update=True)
                if row is None:
                    s.add(FailureRow(frame_set_id=frame_set_id, task_name=name, kind=kind, queue=queue,
                                     payload=payload, failed_at=now()))
                else:
                    row.kind, row.queue, row.payload, row.failed_at = kind, queue, payload, now()
        return moved

    def failure_kinds(self, frame_set_ids: Sequence[str] | None = None) -> dict[str, str]:
        """The kind of each failed set that has one (``transient`` wins over others of the same set)."""
        with self.session() as s:
            q = select(FailureRow.frame_set_id, FailureRow.kind)
            if frame_set_ids is not None:
                q = q.where(FailureRow.frame_set_id.in_(list(frame_set_ids)))
            out: dict[str, str] = {}
            for fsid, kind in s.execute(q):
                if out.get(fsid) != "transient":
                    out[fsid] = kind
            return out

    def parked(self, frame_set_id: str) -> list[ParkedTask]:
        """The failed tasks of a set that can be sent again (those whose message was kept)."""
        with self.session() as s:
            rows = s.scalars(select(FailureRow).where(FailureRow.frame_set_id == frame_set_id,
                                                      FailureRow.task_name != "")
                             .order_by(FailureRow.failed_at))
            return [ParkedTask(r.frame_set_id, r.task_name, r.kind, r.queue, r.payload) for r in rows]

    def requeue(self, frame_set_id: str, *, reason: str) -> bool:
        """The one way out of ``failed``: back to ``queued`` (its failure records removed); True if it moved."""
        with self.session() as s:
            row = s.get(FrameSetRow, frame_set_id, with_for_update=True)
            if row is None or row.state != State.FAILED.value:
                return False
            t = now()
            row.state, row.reason, row.updated_at, row.finished_at = State.QUEUED.value, reason[:MAX_REASON], t, None
            row.queued_at = row.queued_at or t
            s.execute(delete(FailureRow).where(FailureRow.frame_set_id == frame_set_id))
            return True

    def get(self, frame_set_id: str) -> FrameSetStatus | None:
        with self.session() as s:
            row = s.get(FrameSetRow, frame_set_id)
            return _status(row) if row is not None else None

    def list_sets(
        self, *, campaign: str | None = None, states: Sequence[State | str] | None = None
    ) -> list[FrameSetStatus]:
        with self.session() as s:
            q = select(FrameSetRow).order_by(FrameSetRow.created_at, FrameSetRow.frame_set_id)
            if campaign is not None:
                q = q.where(FrameSetRow.campaign == campaign)
            if states:
                q = q.where(FrameSetRow.state.in_([State(x).value for x in states]))
            return [_status(r) for r in s.scalars(q)]

    def counts(self, *, campaign: str | None = None) -> dict[str, int]:
        with self.session() as s:
            q = select(FrameSetRow.state, func.count()).group_by(FrameSetRow.state)
            if campaign is not None:
                q = q.where(FrameSetRow.campaign == campaign)
            return {state: int(n) for state, n in s.execute(q)}

    def campaigns(self) -> list[str]:
        """Every campaign that has a frame set, sorted."""
        with self.session() as s:
            return sorted(str(c) for c in s.scalars(select(FrameSetRow.campaign).distinct()))

    def frames_of(self, frame_set_id: str) -> list[tuple[str, str]]:
        with self.session() as s:
            q = select(FrameRow.sha256, FrameRow.object_key).where(FrameRow.frame_set_id == frame_set_id)
            return [(a, b) for a, b in s.execute(q)]

    # -- deliveries

    def record_delivery(self, task_id: str, retries: int, task_name: str) -> int:
        """Count one more delivery of (task, retry); returns how many there have been, this one included."""
        delivery_id = f"{task_id}:{retries}"
        for _ in range(3):
            try:
                with self.session() as s:
                    row = s.get(DeliveryRow, delivery_id, with_for_update=True)
                    if row is None:
                        s.add(DeliveryRow(delivery_id=delivery_id, task_name=task_name, deliveries=1, first_at=now(), last_at=now()))
                        return 1
                    row.deliveries += 1
                    row.last_at = now()
                    return int(row.deliveries)
            except IntegrityError:
                continue  # a concurrent first delivery inserted it; count again
        raise RuntimeError(f"could not record delivery of task {task_id}")

    def deliveries(self, task_id: str, retries: int = 0) -> int:
        with self.session() as s:
            row = s.get(DeliveryRow, f"{task_id}:{retries}")
            return int(row.deliveries) if row is not None else 0


def _new_set(frame_set_id: str, campaign: str, medium: str, rig_id: str | None, frames_expected: int) -> FrameSetRow:
    t = now()
    return FrameSetRow(frame_set_id=frame_set_id, campaign=campaign, medium=medium, rig_id=rig_id, state=State.CAPTURED.value,
                       frames_expected=frames_expected, frames_uploaded=0, attempts=0, created_at=t, updated_at=t,
                       captured_at=t)


def _locked_set(s: Session, frame_set_id: str, campaign: str, medium: str, rig_id: str | None,
                frames_expected: int) -> FrameSetRow:
    """The set's row, locked for this transaction, created (and flushed) when it does not exist yet."""
    row = s.get(FrameSetRow, frame_set_id, with_for_update=True)
    if row is None:
        row = _new_set(frame_set_id, campaign, medium, rig_id, frames_expected)
        s.add(row)
        s.flush()
    return row


def _advance_row(row: FrameSetRow, state: State, reason: str | None, fields: dict[str, Any]) -> bool:
    """The forward-only state rule (see the module docstring), applied to one row."""
    current = State(row.state)
    if current in TERMINAL:
        return False
    if RANK[state] < RANK[current] or (RANK[state] == RANK[current] and state != State.EXTRACTING):
        return False
    t = now()
    row.state = state.value
    row.updated_at = t
    if reason is not None:
        row.reason = reason[:MAX_REASON]
    elif state in (State.DONE, State.EXTRACTING):
        row.reason = None
    stamp = STAMP[state]
    if getattr(row, stamp) is None:
        setattr(row, stamp, t)
    for name, value in fields.items():
        setattr(row, name, value)
    return True


def _status(row: FrameSetRow) -> FrameSetStatus:
    values = {name: getattr(row, name) for name in FrameSetStatus.__dataclass_fields__}
    values["state"] = State(values["state"])
    return FrameSetStatus(**values)


#: what a wait shows: True for a tqdm bar, or a callable given every set's latest status at each poll
WaitProgress = bool | Callable[[list[FrameSetStatus]], None]


def wait_for_sets(jobs: JobStore, ids: list[str], *, timeout_s: float, progress: WaitProgress = False,
                  check: Callable[[], None] | None = None, desc: str = "extracting",
                  on_finished: Callable[[FrameSetStatus], None] | None = None) -> dict[str, str]:
    """Block until every set is done or failed; returns id → state.

    ``progress``: True for a tqdm bar, or a callable that receives the latest status of every set seen so
    far at each poll (a status line).  ``check()`` runs between polls (it raises when a worker it watches
    died); ``on_finished(status)`` is called once per set as it finishes.
    """
    bar = None
    watch = progress if callable(progress) else None
    latest: dict[str, FrameSetStatus] = {}
    if progress is True and ids:
        from tqdm import tqdm

        bar = tqdm(total=len(ids), desc=desc, unit="set")
    finished: dict[str, str] = {}
    deadline = time.monotonic() + timeout_s
    try:
        while True:
            for i in ids:
                if i in finished:
                    continue
                st = jobs.get(i)
                if st is not None:
                    latest[i] = st
                if st is not None and st.state in TERMINAL:
                    finished[i] = str(st.state)
                    if on_finished is not None:
                        on_finished(st)
                    if bar is not None:
                        bar.update(1)
            if watch is not None:
                watch(list(latest.values()))
            if len(finished) == len(ids):
                return finished
            if check is not None:
                check()
            if time.monotonic() > deadline:
                waiting = [i for i in ids if i not in finished]
                raise TimeoutError(f"{len(waiting)} frame set(s) unfinished after {timeout_s:.0f} s: {waiting[:5]}")
            time.sleep(0.2)
    finally:
        if bar is not None:
            bar.close()


def job_store(settings: PhasecatSettings) -> JobStore:
    """The job tables of ``settings``' database."""
    return JobStore(settings.database.url)
