"""The capture-agent's durable outbox (SQLite, one file next to the agent).

A frame enters the outbox as soon as it is completely written and hashed, and
its row is only marked done once (1) the object store has confirmed the
checksum and (2) its frame set's messages are published. Rows survive the
agent being killed, the store being down and the broker being down; on
restart the agent continues where it stopped. Every state change is one
committed transaction, so a crash loses at most the step in flight, which is
idempotent (create-only, content-addressed upload; result keys on the worker).

Frame states: ``pending`` → ``stored``. Set states: ``open`` → ``closed`` →
``published``.

Every frame and every set carries the key of its capture record (``captures``: campaign, rig, medium,
calibration, coefficients, conditions, options — immutable, keyed by its content hash), and a set is
only ever closed and published with that record: one outbox shared by several captures of a rig (a
campaign of several media) never sends one capture's frames with another's configuration. A set never
mixes captures, and a frame taken for one capture is never taken again for a capture of another medium.
"""

from __future__ import annotations

import logging
import os
import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .capture import CaptureRecord

log = logging.getLogger(__name__)

SCHEMA = """
CREATE TABLE IF NOT EXISTS frames (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    path TEXT NOT NULL,
    filename TEXT NOT NULL,
    sha256 TEXT NOT NULL,
    size_bytes INTEGER NOT NULL,
    mtime_ns INTEGER NOT NULL,
    set_key TEXT NOT NULL,
    role TEXT NOT NULL DEFAULT 'signal',
    exposure_time_s REAL,
    captured_at REAL NOT NULL,
    state TEXT NOT NULL DEFAULT 'pending',
    object_key TEXT,
    bytes_sent INTEGER NOT NULL DEFAULT 0,
    uploads INTEGER NOT NULL DEFAULT 0,
    attempts INTEGER NOT NULL DEFAULT 0,
    last_error TEXT,
    next_try REAL NOT NULL DEFAULT 0,
    stored_at REAL,
    capture_key TEXT,
    UNIQUE (path, sha256)
);
CREATE INDEX IF NOT EXISTS frames_state ON frames (state, next_try);
CREATE INDEX IF NOT EXISTS frames_set ON frames (set_key);
CREATE TABLE IF NOT EXISTS sets (
    set_key TEXT PRIMARY KEY,
    frame_set_id TEXT,
    state TEXT NOT NULL DEFAULT 'open',
    expected INTEGER,
    created_at REAL NOT NULL,
    last_frame_at REAL NOT NULL,
    closed_at REAL,
    published_at REAL,
    attempts INTEGER NOT NULL DEFAULT 0,
    last_error TEXT,
    next_try REAL NOT NULL DEFAULT 0,
    capture_key TEXT
);
CREATE INDEX IF NOT EXISTS sets_state ON sets (state);
CREATE TABLE IF NOT EXISTS captures (
    capture_key TEXT PRIMARY KEY,
    campaign TEXT NOT NULL,
    rig_id TEXT NOT NULL,
    medium TEXT NOT NULL,
    record TEXT NOT NULL,
    created_at REAL NOT NULL
);
"""


class OutboxError(RuntimeError):
    """The outbox cannot be written (disk full, read-only, corrupt): the agent must stop."""


class OutboxConflict(OutboxError):
    """A frame or set already belongs to a capture of another medium, rig or campaign: never mixed."""


@dataclass(frozen=True)
class OutboxFrame:
    id: int
    path: str
    filename: str
    sha256: str
    size_bytes: int
    set_key: str
    role: str
    exposure_time_s: float | None
    captured_at: float
    state: str
    object_key: str | None
    uploads: int
    attempts: int
    last_error: str | None
    capture_key: str | None = None


@dataclass(frozen=True)
class OutboxSet:
    set_key: str
    frame_set_id: str | None
    state: str
    expected: int | None
    created_at: float
    last_frame_at: float
    attempts: int
    last_error: str | None
    capture_key: str | None = None


class Outbox:
    """SQLite outbox; one connection per agent process (the agent is single-threaded)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.db = sqlite3.connect(self.path, timeout=30, isolation_level=None)
            self.db.row_factory = sqlite3.Row
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=FULL")  # an entry acknowledged is an entry on disk
            self._migrate()
            self.db.executescript(SCHEMA)
        except (sqlite3.Error, OSError) as exc:
            raise OutboxError(f"cannot open the outbox {self.path}: {exc}") from exc
        self._captures: dict[str, CaptureRecord] = {}

    def _migrate(self) -> None:
        """An outbox written before captures were recorded: its frames and sets get a ``capture_key``
        column; its unpublished rows (and frames not yet stored), whose configuration is unknown, are
        dropped so that they are taken again (from the rig's folder, by the next scan or run) for the
        capture they belong to. Published, stored rows stay: their files are known, never taken again."""
        cols = {str(r[1]) for r in self.db.execute("PRAGMA table_info(frames)")}
        if not cols or "capture_key" in cols:
            return
        with self.tx() as db:
            db.execute("ALTER TABLE frames ADD COLUMN capture_key TEXT")
            db.execute("ALTER TABLE sets ADD COLUMN capture_key TEXT")
            dropped = db.execute("DELETE FROM frames WHERE state != 'stored' OR set_key NOT IN "
                                 "(SELECT set_key FROM sets WHERE state = 'published')").rowcount
            db.execute("DELETE FROM sets WHERE state != 'published'")
        if dropped:
            log.warning("%s: %d unpublished frame(s) written without a capture record are taken again",
                        self.path, dropped)

    # -- captures

    def register_capture(self, record: CaptureRecord) -> str:
        """Store ``record`` (once: it is immutable, keyed by its content) and return its key."""
        key = record.key
        if key not in self._captures:
            with self.tx() as db:
                db.execute("INSERT OR IGNORE INTO captures (capture_key, campaign, rig_id, medium, record, "
                           "created_at) VALUES (?, ?, ?, ?, ?, ?)",
                           (key, record.campaign, record.rig_id, record.medium, record.to_json(), time.time()))
            self._captures[key] = record
        return key

    def capture(self, key: str) -> CaptureRecord:
        """The capture record ``key``; OutboxError if the outbox has none (a corrupt or foreign file)."""
        if key not in self._captures:
            row = self.db.execute("SELECT record FROM captures WHERE capture_key = ?", (key,)).fetchone()
            if row is None:
                raise OutboxError(f"{self.path}: no capture record {key!r}")
            self._captures[key] = CaptureRecord.from_json(str(row[0]))
        return self._captures[key]

    def close(self) -> None:
        self.db.close()

    @contextmanager
    def tx(self) -> Iterator[sqlite3.Connection]:
        try:
            self.db.execute("BEGIN IMMEDIATE")
            try:
                yield self.db
            except BaseException:
                self.db.execute("ROLLBACK")
                raise
            self.db.execute("COMMIT")
        except sqlite3.OperationalError as exc:
            # "database or disk is full", "attempt to write a readonly database", …
            raise OutboxError(f"cannot write the outbox {self.path}: {exc}") from exc

    # -- frames

    def known(self, path: str, size: int, mtime_ns: int) -> bool:
        row = self.db.execute(
            "SELECT 1 FROM frames WHERE path = ? AND size_bytes = ? AND mtime_ns = ? LIMIT 1", (path, size, mtime_ns)
        ).fetchone()
        return row is not None

    def add_frame(
        self,
        *,
        path: str,
        sha256: str,
        size: int,
        mtime_ns: int,
        set_key: str,
        role: str,
        exposure_time_s: float | None,
        expected: int | None,
        now: float | None = None,
        capture_key: str | None = None,
    ) -> bool:
        """Add a frame (and open its set); False when this (path, sha256) is already in the outbox.

        A path already in the outbox with other bytes (the file changed after it was taken: a partial
        write completed) keeps its one row, which takes the new content and goes back to ``pending``;
        its set is opened again, to be closed, published and extracted anew with the complete frame.

        ``capture_key`` (a :meth:`register_capture` key) is the capture the frame is taken for: its set
        belongs to that capture alone. :class:`OutboxConflict` when the set already belongs to another
        capture, or when these bytes were taken for a capture of another medium, rig or campaign.
        """
        t = time.time() if now is None else now
        with self.tx() as db:
            self._check_owner(db, path=path, sha256=sha256, set_key=set_key, capture_key=capture_key)
            same = db.execute("SELECT 1 FROM frames WHERE path = ? AND sha256 = ?", (path, sha256)).fetchone()
            older = [] if same else db.execute("SELECT id, set_key FROM frames WHERE path = ? ORDER BY id",
                                               (path,)).fetchall()
            if older:
                keep = int(older[0]["id"])
                db.execute(
                    "UPDATE frames SET filename = ?, sha256 = ?, size_bytes = ?, mtime_ns = ?, set_key = ?, role = ?, "
                    "exposure_time_s = ?, captured_at = ?, state = 'pending', object_key = NULL, bytes_sent = 0, "
                    "uploads = 0, attempts = 0, last_error = NULL, next_try = 0, stored_at = NULL, capture_key = ? "
                    "WHERE id = ?",
                    (os.path.basename(path), sha256, size, mtime_ns, set_key, role, exposure_time_s, t, capture_key,
                     keep),
                )
                db.execute("DELETE FROM frames WHERE path = ? AND id != ?", (path, keep))
                for key in {str(r["set_key"]) for r in older} - {set_key}:  # a set left behind, if regrouped
                    db.execute("UPDATE sets SET state = 'open', frame_set_id = NULL, last_frame_at = ? "
                               "WHERE set_key = ?", (t, key))
                db.execute(
                    "INSERT INTO sets (set_key, state, expected, created_at, last_frame_at, capture_key) "
                    "VALUES (?, 'open', ?, ?, ?, ?) "
                    "ON CONFLICT (set_key) DO UPDATE SET state = 'open', frame_set_id = NULL, closed_at = NULL, "
                    "published_at = NULL, attempts = 0, last_error = NULL, next_try = 0, "
                    "last_frame_at = excluded.last_frame_at, expected = COALESCE(excluded.expected, sets.expected), "
                    "capture_key = excluded.capture_key",
                    (set_key, expected, t, t, capture_key),
                )
                return True
            cur = db.execute(
                "INSERT OR IGNORE INTO frames (path, filename, sha256, size_bytes, mtime_ns, set_key, role, "
                "exposure_time_s, captured_at, capture_key) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (path, os.path.basename(path), sha256, size, mtime_ns, set_key, role, exposure_time_s, t,
                 capture_key),
            )
            if cur.rowcount == 0:
                # The same bytes at the same path, rewritten (a rig re-exporting a folder): remember the
                # new size/mtime so the watcher stops re-hashing it on every scan.
                db.execute(
                    "UPDATE frames SET size_bytes = ?, mtime_ns = ? WHERE path = ? AND sha256 = ?",
                    (size, mtime_ns, path, sha256),
                )
                return False
            db.execute(
                "INSERT INTO sets (set_key, state, expected, created_at, last_frame_at, capture_key) "
                "VALUES (?, 'open', ?, ?, ?, ?) "
                "ON CONFLICT (set_key) DO UPDATE SET last_frame_at = excluded.last_frame_at, "
                "expected = COALESCE(excluded.expected, sets.expected)",
                (set_key, expected, t, t, capture_key),
            )
            return True

    def _check_owner(self, db: sqlite3.Connection, *, path: str, sha256: str, set_key: str,
                     capture_key: str | None) -> None:
        """Refuse to mix captures: the set ``set_key`` and the bytes at ``path`` keep the capture they have."""
        taken = db.execute("SELECT capture_key FROM frames WHERE path = ? AND sha256 = ?", (path, sha256)).fetchone()
        if taken is not None and None not in (taken[0], capture_key) and taken[0] != capture_key:
            mine, theirs = self.capture(str(capture_key)), self.capture(str(taken[0]))
            if (mine.medium, mine.rig_id, mine.campaign) != (theirs.medium, theirs.rig_id, theirs.campaign):
                raise OutboxConflict(f"{path}: already taken for {theirs.describe()}; it is never published as "
                                     f"{mine.describe()}")
        if taken is not None:  # the same bytes again: nothing is added, the row keeps its capture
            return
        row = db.execute("SELECT capture_key, state FROM sets WHERE set_key = ?", (set_key,)).fetchone()
        replacing = db.execute("SELECT 1 FROM frames WHERE path = ? AND sha256 != ? LIMIT 1",
                               (path, sha256)).fetchone() is not None
        # a frame arriving late in a published set of another capture is only stored (never extracted);
        # anything that would (re)open such a set is refused
        if row is not None and row[0] != capture_key and (row[1] != "published" or replacing):
            owner = self._describe(row[0])
            raise OutboxConflict(
                f"{os.path.basename(path)}: its frame set {set_key!r} already belongs to {owner}; a set never "
                f"mixes captures — give this capture's frames their own folder or file names")

    def _describe(self, key: str | None) -> str:
        return "a capture without a record" if key is None else f"the capture of {self.capture(key).describe()}"

    def set_state(self, set_key: str) -> str | None:
        row = self.db.execute("SELECT state FROM sets WHERE set_key = ?", (set_key,)).fetchone()
        return str(row[0]) if row is not None else None

    def taken_at(self, path: str) -> tuple[str, str | None] | None:
        """(sha256, frame set id of its set) of the content taken for ``path``, or None when it is new."""
        row = self.db.execute(
            "SELECT f.sha256, s.frame_set_id FROM frames f LEFT JOIN sets s ON s.set_key = f.set_key "
            "WHERE f.path = ? ORDER BY f.id DESC LIMIT 1", (path,)).fetchone()
        return (str(row[0]), row[1]) if row is not None else None

    def due_uploads(self, now: float | None = None, limit: int = 100) -> list[OutboxFrame]:
        t = time.time() if now is None else now
        rows = self.db.execute(
            "SELECT * FROM frames WHERE state = 'pending' AND next_try <= ? ORDER BY id LIMIT ?", (t, limit)
        ).fetchall()
        return [_frame(r) for r in rows]

    def mark_stored(self, frame_id: int, *, object_key: str, bytes_sent: int) -> None:
        with self.tx() as db:
            db.execute(
                "UPDATE frames SET state = 'stored', object_key = ?, bytes_sent = bytes_sent + ?, "
                "uploads = uploads + ?, stored_at = ?, last_error = NULL WHERE id = ?",
                (object_key, bytes_sent, 1 if bytes_sent else 0, time.time(), frame_id),
            )

    def mark_upload_failed(self, frame_id: int, error: str, retry_in_s: float) -> None:
        with self.tx() as db:
            db.execute(
                "UPDATE frames SET attempts = attempts + 1, last_error = ?, next_try = ? WHERE id = ?",
                (error[:1000], time.time() + retry_in_s, frame_id),
            )

    def frames_of(self, set_key: str) -> list[OutboxFrame]:
        rows = self.db.execute("SELECT * FROM frames WHERE set_key = ? ORDER BY filename", (set_key,)).fetchall()
        return [_frame(r) for r in rows]

    # -- sets

    def open_sets(self) -> list[OutboxSet]:
        return [_set(r) for r in self.db.execute("SELECT * FROM sets WHERE state = 'open' ORDER BY created_at")]

    def close_set(self, set_key: str, frame_set_id: str) -> None:
        with self.tx() as db:
            db.execute(
                "UPDATE sets SET state = 'closed', frame_set_id = ?, closed_at = ? WHERE set_key = ? AND state = 'open'",
                (frame_set_id, time.time(), set_key),
            )

    def due_publishes(self, now: float | None = None) -> list[OutboxSet]:
        """Closed sets whose frames are all stored and whose next try is due."""
        t = time.time() if now is None else now
        rows = self.db.execute(
            "SELECT s.* FROM sets s WHERE s.state = 'closed' AND s.next_try <= ? AND NOT EXISTS "
            "(SELECT 1 FROM frames f WHERE f.set_key = s.set_key AND f.state != 'stored') ORDER BY s.closed_at",
            (t,),
        ).fetchall()
        return [_set(r) for r in rows]

    def mark_published(self, set_key: str) -> None:
        with self.tx() as db:
            db.execute(
                "UPDATE sets SET state = 'published', published_at = ?, last_error = NULL WHERE set_key = ?",
                (time.time(), set_key),
            )

    def mark_publish_failed(self, set_key: str, error: str, retry_in_s: float) -> None:
        with self.tx() as db:
            db.execute(
                "UPDATE sets SET attempts = attempts + 1, last_error = ?, next_try = ? WHERE set_key = ?",
                (error[:1000], time.time() + retry_in_s, set_key),
            )

    def published_frames(self) -> list[OutboxFrame]:
        rows = self.db.execute(
            "SELECT f.* FROM frames f JOIN sets s ON s.set_key = f.set_key WHERE s.state = 'published'"
        ).fetchall()
        return [_frame(r) for r in rows]

    # -- overview

    def depth(self) -> dict[str, int]:
        """Outbox depth: frames waiting for the store, sets waiting to close or to be published."""
        q = self.db.execute
        return {
            "frames_pending_upload": int(q("SELECT COUNT(*) FROM frames WHERE state = 'pending'").fetchone()[0]),
            "sets_open": int(q("SELECT COUNT(*) FROM sets WHERE state = 'open'").fetchone()[0]),
            "sets_pending_publish": int(q("SELECT COUNT(*) FROM sets WHERE state = 'closed'").fetchone()[0]),
        }

    def idle(self) -> bool:
        d = self.depth()
        return not any(d.values())

    def all_frames(self) -> list[OutboxFrame]:
        return [_frame(r) for r in self.db.execute("SELECT * FROM frames ORDER BY id")]

    def all_sets(self) -> list[OutboxSet]:
        return [_set(r) for r in self.db.execute("SELECT * FROM sets ORDER BY created_at")]


def _frame(r: sqlite3.Row) -> OutboxFrame:
    return OutboxFrame(**{k: r[k] for k in OutboxFrame.__dataclass_fields__})


def _set(r: sqlite3.Row) -> OutboxSet:
    return OutboxSet(**{k: r[k] for k in OutboxSet.__dataclass_fields__})


def as_dicts(items: list[Any]) -> list[dict[str, Any]]:
    return [dict(i.__dict__) for i in items]
