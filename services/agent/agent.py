"""The capture-agent loop: watch → hash → outbox → upload → close sets → publish.

Single-threaded and restartable: every step reads its work from the outbox
and records its outcome there, so killing the agent at any point loses
nothing and uploads nothing twice (the store is also create-only and
content-addressed, so even a repeated PUT writes nothing).
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Concatenate, ParamSpec

from celery import Celery

from phasecat import schemas
from phasecat.schemas import ExtractionOptions, RigCalibration

from .. import metrics
from ..jobs import JobStore, State
from ..keys import queued_request_key
from ..stores import ObjectStore, StoreError, sha256_file
from .capture import CaptureRecord
from .grouping import Grouper
from .outbox import Outbox, OutboxError, OutboxFrame, OutboxSet
from .publisher import build_messages, frame_set_id, send
from .uploader import AgentFatal, Backoff, upload_due
from .watcher import RAW_EXTENSIONS, CompletenessTracker, Wakeup, list_candidates

log = logging.getLogger(__name__)
P = ParamSpec("P")


@dataclass
class AgentConfig:
    rig_id: str
    campaign: str
    medium: str
    calibration: RigCalibration
    coefficients: dict[schemas.Channel, schemas.ChannelCoefficients] | None = None
    options: ExtractionOptions = field(default_factory=ExtractionOptions)
    #: measurement conditions carried by every ExtractionRequest (and so into the catalogue)
    conditions: schemas.MeasurementConditions | None = None
    watch_dir: Path | None = None
    recursive: bool = False
    frames_per_set: int | None = None
    settle_s: float = 2.0
    #: completeness by the file's own structure too (TIFF IFDs and strips within its size, else LibRaw)
    check_structure: bool = True
    #: a file unchanged this long but never whole is taken anyway (its set fails with the reason), s
    incomplete_after_s: float = 300.0
    group_timeout_s: float = 30.0
    poll_s: float = 1.0
    retry_base_s: float = 0.5
    retry_max_s: float = 30.0
    delete_after_publish: bool = False
    publish_to_catalogue: bool = True
    extensions: frozenset[str] = RAW_EXTENSIONS
    agent_id: str = field(default_factory=lambda: f"{socket.gethostname()}:{os.getpid()}")


class CaptureAgent:
    """One rig's agent. ``jobs`` (optional) gets the captured/uploaded/queued states directly."""

    def __init__(
        self,
        config: AgentConfig,
        *,
        outbox: Outbox,
        store: ObjectStore,
        celery_app: Celery,
        jobs: JobStore | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.cfg = config
        self.outbox = outbox
        self.store = store
        self.celery_app = celery_app
        self.jobs = jobs
        self.clock = clock
        self.tracker = CompletenessTracker(config.settle_s, incomplete_after_s=config.incomplete_after_s,
                                           **({} if config.check_structure else {"check": None}))
        self._draining = False
        self.grouper = Grouper(frames_per_set=config.frames_per_set)
        self.store_backoff = Backoff(config.retry_base_s, config.retry_max_s)
        self.broker_backoff = Backoff(config.retry_base_s, config.retry_max_s)
        self._jobs_warned = False
        self._wakeup: Wakeup | None = None
        try:  # the frames this agent takes carry this record; any set is drained with its own record
            self.capture_key = outbox.register_capture(CaptureRecord.of(config))
        except OutboxError as exc:
            raise AgentFatal(str(exc)) from exc

    def record_of(self, item: OutboxSet | OutboxFrame) -> CaptureRecord:
        """The capture a set or frame was taken for (OutboxError when it has no record)."""
        if item.capture_key is None:
            what = f"frame set {item.set_key}" if isinstance(item, OutboxSet) else f"frame {item.filename}"
            raise OutboxError(f"{self.outbox.path}: {what} has no capture record")
        return self.outbox.capture(item.capture_key)

    # -- steps

    def add_file(self, path: str | os.PathLike[str], *, now: float | None = None) -> bool:
        """Hash a complete file and put it in the outbox; False if it was already there."""
        p = os.path.abspath(path)
        try:
            st = os.stat(p)
            if self.outbox.known(p, st.st_size, st.st_mtime_ns):
                return False
            sha, size = sha256_file(p)
        except FileNotFoundError as exc:
            raise AgentFatal(f"{p}: no such file") from exc
        except OSError as exc:  # PermissionError, I/O error: a person has to look
            raise AgentFatal(f"{p}: cannot read the frame: {exc}") from exc
        place = self.grouper.place(p)
        expected = place.expected
        if expected is None and self.cfg.frames_per_set is not None:
            expected = self.cfg.frames_per_set
        state = self.outbox.set_state(place.set_key)
        before = self.outbox.taken_at(p)
        try:
            added = self.outbox.add_frame(
                path=p, sha256=sha, size=size, mtime_ns=st.st_mtime_ns, set_key=place.set_key, role=place.role,
                exposure_time_s=place.exposure_time_s, expected=expected, now=now, capture_key=self.capture_key,
            )
        except OutboxError as exc:  # disk full, read-only: nothing is safe until a person fixes it
            raise AgentFatal(f"{p}: not taken: {exc}") from exc
        if added and before is not None and before[0] != sha:
            # the file changed after it was taken (a partial write completed): its set runs again with it
            log.warning("%s changed after it was taken (%d bytes now): it replaces the earlier content in set "
                        "%s, which is extracted again", os.path.basename(p), size, place.set_key)
            if before[1]:
                self._record(JobStore.note, before[1], reason=f"superseded: {os.path.basename(p)} changed after "
                             "it was taken; its set is extracted again with the new content")
        elif added and state not in (None, "open"):
            log.warning("%s arrived after its set %s was %s: it is stored but not part of that extraction",
                        os.path.basename(p), place.set_key, state)
        elif added:
            log.info("captured %s (%s, set %s, %d bytes)", os.path.basename(p), place.role, place.set_key, size)
        else:
            log.debug("%s is unchanged (same bytes already in the outbox)", os.path.basename(p))
        return added

    def scan(self, now: float) -> int:
        if self.cfg.watch_dir is None:
            return 0
        try:
            files = list_candidates(self.cfg.watch_dir, self.cfg.extensions, recursive=self.cfg.recursive)
        except OSError as exc:
            raise AgentFatal(f"{self.cfg.watch_dir}: cannot list the folder: {exc}") from exc
        added = 0
        for f in self.tracker.complete(files, now, final=self._draining):
            if self.outbox.known(f.path, f.size, f.mtime_ns):
                continue
            added += int(self.add_file(f.path, now=now))
        return added

    def close_sets(self, now: float, *, flush: bool = False) -> int:
        """Close sets that are complete (expected count reached, quiet period over, or ``flush``).

        A set expecting more frames (``--frames-per-set``, a manifest) that stays incomplete for
        ``group_timeout_s`` is closed as ``failed`` with the reason, and never extracted.
        """
        closed = 0
        for s in self.outbox.open_sets():
            frames = self.outbox.frames_of(s.set_key)
            complete = s.expected is not None and len(frames) >= s.expected
            quiet = now - s.last_frame_at >= self.cfg.group_timeout_s
            if not (complete or quiet or flush):
                continue
            # closed by the quiet period with frames still missing (a drain's flush takes what is there)
            incomplete = s.expected is not None and not complete and not flush
            rec = self.record_of(s)  # the set's own capture, whichever agent drains the outbox
            fsid = frame_set_id(rec.campaign, s.set_key, frames)
            self.outbox.close_set(s.set_key, fsid)
            self._record(JobStore.ensure_set, fsid, campaign=rec.campaign, medium=rec.medium,
                         rig_id=rec.rig_id, frames_expected=len(frames))
            closed += 1
            if incomplete:  # a bracket with frames missing is never extracted: say so and let it go
                reason = (f"incomplete: {len(frames)} of {s.expected} frames, none new for "
                          f"{self.cfg.group_timeout_s:g} s (--group-timeout-s)")
                self._record(JobStore.fail, fsid, reason)
                self.outbox.mark_published(s.set_key)
                log.error("frame set %s %s", fsid, reason)
                continue
            log.info("frame set %s complete: %d frames", fsid, len(frames))
        return closed

    def upload(self) -> int:
        return upload_due(self.outbox, self.store, self.store_backoff, record_of=self.record_of)

    def publish(self, now: float) -> int:
        if not self.broker_backoff.ready(now):
            return 0
        published = 0
        for s in self.outbox.due_publishes(now):
            frames = self.outbox.frames_of(s.set_key)
            fsid = s.frame_set_id
            assert fsid is not None
            self._record(JobStore.advance, fsid, State.UPLOADED)
            rec = self.record_of(s)  # never this agent's configuration: the set's own capture
            try:
                captured, request = build_messages(
                    s, frames, rig_id=rec.rig_id, campaign=rec.campaign, medium=rec.medium,
                    calibration=rec.calibration, coefficients=rec.coefficients, options=rec.options,
                    publish=rec.publish, agent_id=self.cfg.agent_id, conditions=rec.conditions,
                )
            except ValueError as exc:
                # a set without a signal frame can never be extracted: record why and do not retry
                self._record(JobStore.fail, fsid, str(exc))
                self.outbox.mark_published(s.set_key)
                log.error("%s", exc)
                continue
            try:
                # kept in the store first: a broker that loses the message (restarted without persistence)
                # leaves the set queued, and `phasecat doctor --repair` sends it again from there
                self.store.put_json(queued_request_key(fsid), request.model_dump(mode="json"))
            except StoreError as exc:
                delay = self.store_backoff.failed(time.time())
                self.outbox.mark_publish_failed(s.set_key, f"{type(exc).__name__}: {exc}", delay)
                log.warning("store unavailable for the set's request, retrying in %.1f s: %s", delay, exc)
                break
            try:
                send(self.celery_app, captured, request)
            except Exception as exc:  # kombu OperationalError, redis ConnectionError, socket errors
                delay = self.broker_backoff.failed(time.time())
                metrics.PUBLISH_ERRORS.labels(type(exc).__name__.lower()).inc()
                self.outbox.mark_publish_failed(s.set_key, f"{type(exc).__name__}: {exc}", delay)
                log.warning("broker unavailable, retrying in %.1f s: %s", delay, exc)
                break
            self.broker_backoff.ok()
            self.outbox.mark_published(s.set_key)
            metrics.SETS_PUBLISHED.inc()
            self._record(JobStore.advance, fsid, State.QUEUED)
            published += 1
            log.info("queued extraction of %s", s.frame_set_id)
            if self.cfg.delete_after_publish:
                for f in frames:
                    try:
                        os.unlink(f.path)
                    except FileNotFoundError:
                        pass
        return published

    def _record(self, write: Callable[Concatenate[JobStore, P], object], *args: P.args, **kwargs: P.kwargs) -> None:
        """``write(jobs, *args, **kwargs)`` on the job tables, if any; a failure is logged once, never fatal."""
        if self.jobs is None:
            return
        try:
            write(self.jobs, *args, **kwargs)
        except Exception as exc:  # the outbox is the truth; the status table is a convenience here
            if not self._jobs_warned:
                log.warning("cannot write the job status table (continuing without it): %s", exc)
                self._jobs_warned = True

    # -- loop

    def step(self, *, flush: bool = False) -> dict[str, int]:
        now = self.clock()
        try:
            added = self.scan(now)
            closed = self.close_sets(now, flush=flush)
            stored = self.upload()
            published = self.publish(self.clock())
        except OutboxError as exc:
            raise AgentFatal(str(exc)) from exc
        return {"added": added, "closed": closed, "stored": stored, "published": published}

    def pending_files(self) -> int:
        """RAW files in the folder not (yet) in the outbox (still being written, or not yet scanned)."""
        if self.cfg.watch_dir is None:
            return 0
        files = list_candidates(self.cfg.watch_dir, self.cfg.extensions, recursive=self.cfg.recursive)
        return sum(1 for f in files if not self.outbox.known(f.path, f.size, f.mtime_ns))

    def run(self, *, drain: bool = False, stop: Callable[[], bool] | None = None, timeout_s: float | None = None) -> int:
        """Run until ``stop()``; with ``drain``, return once the folder is empty of new frames and the
        outbox is empty (every set published). Returns 0, or 1 when ``timeout_s`` ran out first."""
        self._wakeup = Wakeup(self.cfg.watch_dir, self.cfg.recursive) if not drain else None
        self._draining = drain  # a drain takes the folder as written: settled files are final
        started = time.monotonic()
        try:
            while True:
                flush = drain and self.pending_files() == 0
                self.step(flush=flush)
                if drain and flush and self.outbox.idle() and self.pending_files() == 0:
                    return 0
                if stop is not None and stop():
                    return 0
                if timeout_s is not None and time.monotonic() - started > timeout_s:
                    log.error("gave up after %.0f s with %s still in the outbox", timeout_s, self.outbox.depth())
                    return 1
                if self._wakeup is not None:
                    self._wakeup.wait(self.cfg.poll_s)
                else:
                    time.sleep(min(self.cfg.poll_s, 0.2) if drain else self.cfg.poll_s)
        finally:
            if self._wakeup is not None:
                self._wakeup.stop()

    def add_files(self, paths: Iterable[str | os.PathLike[str]]) -> int:
        return sum(int(self.add_file(p)) for p in paths)


def outbox_collector(outbox_path: str | os.PathLike[str]) -> metrics.CallbackCollector:
    """``phasecat_agent_outbox_depth{kind}`` read from the outbox at scrape time (own connection)."""

    def probe() -> dict[str, float]:
        box = Outbox(outbox_path)
        try:
            return {k: float(v) for k, v in box.depth().items()}
        finally:
            box.close()

    return metrics.CallbackCollector("phasecat_agent_outbox_depth", "Entries waiting in the agent's outbox", "kind", probe)
