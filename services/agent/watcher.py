"""Notice RAW files in a folder once they are completely written.

Polling is the ground truth (it works on network shares and after a restart);
watchdog, when it can watch the folder, only wakes the loop early. A file
counts as complete when both hold:

* **its own structure is whole** (:func:`~phasecat.services.agent.structure.structure_problem`: a
  TIFF-based RAW's IFDs, SubIFDs, strips and tiles all lie within its size; any other format opens in
  LibRaw), so a writer that pauses longer than ``settle_s`` in the middle of a frame is waited for;
* its size and modification time have not changed for ``settle_s`` seconds *and* it is at least
  ``settle_s`` old, so a tethering tool still appending (to a file already whole, e.g. a preview IFD)
  is left alone.

A file that stays unchanged but never becomes whole for ``incomplete_after_s`` (a card that filled up, a
pulled cable) is taken anyway, with a warning, so that its set fails with the reader's reason instead of
waiting for ever. Temporary names (dot files, ``*.part``, ``*.tmp``, ``*.crdownload``, ``*~``) are never
picked up: rig software that writes a temporary name and renames it when done is seen the moment it
renames (docs/pipeline.md, "Writing frames").
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .structure import structure_problem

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


StructureCheck = Callable[[str], "str | None"]


class CompletenessTracker:
    """Decides when a file is completely written (see the module doc).

    ``check(path)`` returns None for a structurally whole file, else why not (default
    :func:`structure_problem`; None disables it: timing alone). It runs once per (size, mtime) of a
    settled file — the same bytes give the same answer.
    """

    def __init__(self, settle_s: float = 2.0, *, check: StructureCheck | None = structure_problem,
                 incomplete_after_s: float = 300.0) -> None:
        if settle_s < 0:
            raise ValueError(f"settle_s must be ≥ 0 s, got {settle_s!r}")
        if incomplete_after_s < 0:
            raise ValueError(f"incomplete_after_s must be ≥ 0 s, got {incomplete_after_s!r}")
        self.settle_s = settle_s
        self.check = check
        self.incomplete_after_s = incomplete_after_s
        self._seen: dict[str, tuple[int, int, float]] = {}  # path → (size, mtime_ns, first seen unchanged)
        self._verdict: dict[str, tuple[int, int, str | None]] = {}  # path → (size, mtime_ns, problem)
        self._warned: dict[str, tuple[int, int]] = {}  # taken although not whole (warned once)

    def problem(self, f: FileState) -> str | None:
        """Why ``f`` is not structurally whole (cached per size and mtime), or None."""
        if self.check is None:
            return None
        cached = self._verdict.get(f.path)
        if cached is not None and cached[:2] == (f.size, f.mtime_ns):
            return cached[2]
        problem = self.check(f.path)
        self._verdict[f.path] = (f.size, f.mtime_ns, problem)
        if problem is not None:
            log.info("%s is not whole yet (%s); waiting", os.path.basename(f.path), problem)
        return problem

    def complete(self, files: Iterable[FileState], now: float, *, final: bool = False) -> list[FileState]:
        """The files that are complete at time ``now`` (seconds, ``time.time()`` clock).

        ``final`` (a drain over a folder already written): a settled file is taken even when its
        structure is not whole — its set then fails with the reader's reason.
        """
        done: list[FileState] = []
        present = set()
        for f in files:
            present.add(f.path)
            prev = self._seen.get(f.path)
            changed = prev is not None and (prev[0], prev[1]) != (f.size, f.mtime_ns)
            if prev is None or changed:
                self._seen[f.path] = (f.size, f.mtime_ns, now)
            # Every write bumps the mtime: an unchanged file whose mtime is settle_s old has settled.
            age = now - f.mtime_ns / 1e9
            if not (f.size > 0 and not changed and age >= self.settle_s):
                continue
            problem = self.problem(f)
            quiet = now - self._seen[f.path][2]
            if problem is None:
                done.append(f)
            elif final or quiet >= self.incomplete_after_s:
                if self._warned.get(f.path) != (f.size, f.mtime_ns):
                    self._warned[f.path] = (f.size, f.mtime_ns)
                    log.warning("%s taken although not whole (%s): unchanged for %.0f s", os.path.basename(f.path),
                                problem, quiet)
                done.append(f)
        for gone in set(self._seen) - present:
            del self._seen[gone]
            self._verdict.pop(gone, None)
            self._warned.pop(gone, None)
        return done

    def forget(self, path: str) -> None:
        self._seen.pop(path, None)
        self._verdict.pop(path, None)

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
