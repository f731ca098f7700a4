"""Upload outbox frames to the object store (create-only, server-verified SHA-256)."""

from __future__ import annotations

import errno
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

from .. import metrics
from ..keys import frame_key
from ..stores import (
    ChecksumMismatch,
    ObjectConflict,
    ObjectStore,
    StoreError,
    StoreUnavailable,
    sha256_file,
)
from .capture import CaptureRecord
from .outbox import Outbox, OutboxFrame

log = logging.getLogger(__name__)


class AgentFatal(RuntimeError):
    """A problem a person must fix (unreadable or vanished file, disk full): the agent stops, loudly."""


@dataclass
class Backoff:
    """Exponential backoff shared by every request to one service."""

    base_s: float = 0.5
    max_s: float = 30.0
    failures: int = 0
    until: float = 0.0

    def ready(self, now: float) -> bool:
        return now >= self.until

    def failed(self, now: float) -> float:
        self.failures += 1
        delay = float(min(self.max_s, self.base_s * 2 ** (self.failures - 1)))
        self.until = now + delay
        return delay

    def ok(self) -> None:
        self.failures = 0
        self.until = 0.0


def upload_frame(store: ObjectStore, frame: OutboxFrame, *, rig_id: str, campaign: str, medium: str) -> tuple[str, int]:
    """Upload one frame; returns (object key, bytes sent — 0 if it was already stored)."""
    if not os.path.exists(frame.path):
        raise AgentFatal(f"{frame.path}: the frame vanished before it was uploaded (outbox entry {frame.id})")
    t0 = time.perf_counter()
    try:
        put = store.put_frame(
            frame.path,
            sha256=frame.sha256,
            metadata={"filename": frame.filename, "rig": rig_id, "campaign": campaign, "medium": medium,
                      "role": frame.role},
        )
    except PermissionError as exc:
        raise AgentFatal(f"{frame.path}: cannot read the frame: {exc}") from exc
    except ChecksumMismatch as exc:
        now_sha, _ = sha256_file(frame.path)
        if now_sha != frame.sha256:
            raise AgentFatal(
                f"{frame.path}: the file changed after it was hashed (was {frame.sha256[:12]}…, now {now_sha[:12]}…); "
                "a frame must not be rewritten once complete"
            ) from exc
        raise
    except ObjectConflict as exc:
        raise AgentFatal(f"{frame.path}: {exc}") from exc
    metrics.UPLOAD_SECONDS.observe(time.perf_counter() - t0)
    if put.created:
        metrics.FRAMES_UPLOADED.inc()
        metrics.BYTES_UPLOADED.inc(put.size)
        return put.key, put.size
    metrics.FRAMES_ALREADY_STORED.inc()
    return put.key, 0


def upload_due(outbox: Outbox, store: ObjectStore, backoff: Backoff, *,
               record_of: Callable[[OutboxFrame], CaptureRecord], limit: int = 50) -> int:
    """Upload due frames until the store fails; returns how many were stored this round. Each frame's
    metadata (rig, campaign, medium) is its own capture's, ``record_of(frame)``."""
    now = time.time()
    if not backoff.ready(now):
        return 0
    stored = 0
    for frame in outbox.due_uploads(now, limit=limit):
        rec = record_of(frame)
        try:
            key, sent = upload_frame(store, frame, rig_id=rec.rig_id, campaign=rec.campaign, medium=rec.medium)
        except StoreUnavailable as exc:
            delay = backoff.failed(time.time())
            metrics.UPLOAD_ERRORS.labels("unavailable").inc()
            outbox.mark_upload_failed(frame.id, str(exc), delay)
            log.warning("store unavailable, retrying in %.1f s: %s", delay, exc)
            break
        except OSError as exc:
            if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):  # retrying cannot help: a person must
                raise AgentFatal(f"cannot store {frame.filename} in {store.where}: {exc.strerror or exc} "
                                 "(the store's disk is full)") from exc
            delay = backoff.failed(time.time())
            metrics.UPLOAD_ERRORS.labels(type(exc).__name__.lower()).inc()
            outbox.mark_upload_failed(frame.id, f"{type(exc).__name__}: {exc}", delay)
            log.warning("upload of %s failed, retrying in %.1f s: %s", frame.filename, delay, exc)
            continue
        except StoreError as exc:
            delay = backoff.failed(time.time())
            metrics.UPLOAD_ERRORS.labels(type(exc).__name__.lower()).inc()
            outbox.mark_upload_failed(frame.id, f"{type(exc).__name__}: {exc}", delay)
            log.warning("upload of %s failed, retrying in %.1f s: %s", frame.filename, delay, exc)
            continue
        backoff.ok()
        outbox.mark_stored(frame.id, object_key=key, bytes_sent=sent)
        assert key == frame_key(frame.sha256)
        stored += 1
        log.info("stored %s as %s (%s)", frame.filename, key, "uploaded" if sent else "already there")
    return stored
