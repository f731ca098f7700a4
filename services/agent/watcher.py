"""Notice RAW files in a folder once they are completely written.

Polling is the ground truth (it works on network shares and after a restart);
watchdog, when it can watch the folder, only wakes the loop early. A file
counts as complete once its size and modification time have not changed for
``settle_s`` seconds *and* it is at least ``settle_s`` old, so a camera
tethering tool still writing it is left alone. Temporary names (dot files,
``*.part``, ``*.tmp``, ``*.crdownload``, ``*~``) are never picked up: tools
that write a temporary file and rename it are seen the moment they rename.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

#: RAW containers LibRaw reads, plus linear TIFF (all lower case)
RAW_EXTENSIONS = frozenset(
    {".dng", ".cr2", ".cr3", ".crw", ".nef", ".nrw", ".arw", ".srf", ".sr2", ".raf", ".orf", ".rw2", ".pef",
     ".srw", ".3fr", ".iiq", ".erf", ".kdc", ".mef", ".mos", ".raw", ".rwl", ".x3f", ".tif", ".tiff"}
)
TEMP_SUFFIXES = (".part", ".tmp", ".crdownload", ".partial", "~", ".swp")


@dataclass(frozen=True)
class FileState:
    path: str
    size: int
    mtime_ns: int


def is_candidate(name: str, extensions: Iterable[str] = RAW_EXTENSIONS) -> bool:
    if name.startswith(".") or name.lower().endswith(TEMP_SUFFIXES):
        return False
    return Path(name).suffix.lower() in set(extensions)


def list_candidates(directory: str | os.PathLike[str], extensions: Iterable[str] = RAW_EXTENSIONS,
                    recursive: bool = False) -> list[FileState]:
    """Current RAW-looking files under ``directory`` with their size and mtime."""
    exts = set(extensions)
    out: list[FileState] = []
    root = Path(directory)
    walker = os.walk(root) if recursive else [(str(root), [], os.listdir(root))]
    for dirpath, _dirs, files in walker:
        for name in files:
            if not is_candidate(name, exts):
                continue
            path = os.path.join(dirpath, name)
            try:
                st = os.stat(path)
            except FileNotFoundError:  # renamed or removed between listdir and stat
                continue
            if not os.path.isfile(path):
                continue
            out.append(FileState(os.path.abspath(path), st.st_size, st.st_mtime_ns))
    return sorted(out, key=lambda f: f.path)


class CompletenessTracker:
    """Decides when a file has stopped changing."""

    def __init__(self, settle_s: float = 2.0) -> None:
        if settle_s < 0:
            raise ValueError(f"settle_s must be ≥ 0 s, got {settle_s!r}")
        self.settle_s = settle_s
        self._seen: dict[str, tuple[int, int, float]] = {}  # path → (size, mtime_ns, first seen unchanged)

    def complete(self, files: Iterable[FileState], now: float) -> list[FileState]:
        """The files that are complete at time ``now`` (seconds, ``time.time()`` clock)."""
        done: list[FileState] = []
        present = set()
        for f in files:
            present.add(f.path)
            prev = self._seen.get(f.path)
            changed = prev is not None and (prev[0], prev[1]) != (f.size, f.mtime_ns)
            if prev is None or changed:
                self._seen[f.path] = (f.size, f.mtime_ns, now)
            # Every write bumps the mtime: an unchanged file whose mtime is settle_s old is complete.
            age = now - f.mtime_ns / 1e9
            if f.size > 0 and not changed and age >= self.settle_s:
                done.append(f)
        for gone in set(self._seen) - present:
            del self._seen[gone]
        return done

    def forget(self, path: str) -> None:
        self._seen.pop(path, None)

    def waiting(self) -> int:
        """Files seen but not yet complete (or not yet taken)."""
        return len(self._seen)


class Wakeup:
    """An event set by watchdog on any change in the folder (if watchdog can watch it)."""

    def __init__(self, directory: str | os.PathLike[str] | None, recursive: bool = False) -> None:
        self.event = threading.Event()
        self._observer: Any = None
        if directory is None:
            return
        try:
            from watchdog.events import FileSystemEventHandler
            from watchdog.observers import Observer

            event = self.event

            class _Handler(FileSystemEventHandler):
                def on_any_event(self, _e: Any) -> None:
                    event.set()

            observer = Observer()
            observer.schedule(_Handler(), str(directory), recursive=recursive)
            observer.daemon = True
            observer.start()
            self._observer = observer
        except Exception:  # inotify limits, unsupported file systems: polling alone is fine
            log.info("watchdog cannot watch %s; polling only", directory, exc_info=True)

    def wait(self, timeout: float) -> None:
        self.event.wait(timeout)
        self.event.clear()

    def stop(self) -> None:
        if self._observer is not None:
            self._observer.stop()
            self._observer.join(timeout=2)
