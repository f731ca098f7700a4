"""Output destinations checked before any computation: a command that cannot write its result fails
at once in one line (``ValueError``), not with a traceback after minutes of work."""

from __future__ import annotations

import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any


def check_output_path(path: str | os.PathLike[str] | None, *, option: str = "--out", directory: bool = False) -> None:
    """Raise ``ValueError`` naming ``option`` when ``path`` cannot be written.

    ``directory``: the option names a folder (created when missing), and an existing file is refused.
    Otherwise it names a file, and an existing directory is refused.  Missing parents are fine when the nearest existing ancestor is a writable
    directory (the command creates them); writability is probed by creating and removing a temporary
    file there, which catches read-only filesystems and permissions alike.
    """
    if path is None:
        return
    target = Path(path)
    if target.is_dir() and not directory:
        raise ValueError(f"{option} {str(path)!r} is an existing directory; give a file name")
    if directory and target.exists() and not target.is_dir():
        raise ValueError(f"{option} {str(path)!r} is an existing file; give a folder")
    probe_dir = target if (directory and target.is_dir()) else target.parent
    ancestor = probe_dir
    while not ancestor.exists():
        if ancestor.parent == ancestor:
            break
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ValueError(f"{option} {str(path)!r}: {str(ancestor)!r} is not a directory")
    try:
        with tempfile.TemporaryFile(dir=ancestor, prefix=".phasecat-probe-"):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise ValueError(f"{option} {str(path)!r} cannot be written: {reason} ({str(ancestor)!r})") from None
    if target.exists() and not target.is_dir() and not os.access(target, os.W_OK):
        # replaced atomically (the directory allows it), but the user asked for an unwritable file
        raise ValueError(f"{option} {str(path)!r} exists and is not writable")


def _umask() -> int:
    """The process umask (read by setting and restoring it: POSIX offers no other way)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def replace_output(tmp: str | os.PathLike[str], target: str | os.PathLike[str]) -> None:
    """Rename a finished temporary file over ``target`` with the mode a plain ``open()`` would give.

    ``tempfile.mkstemp`` creates files 0600; an output file is the user's, so it gets
    ``0o666 & ~umask`` like any file their shell writes.
    """
    if _special(target):  # /dev/null, a FIFO: write into it, never rename over it
        with open(tmp, "rb") as src, open(target, "wb") as dst:
            while chunk := src.read(1 << 20):
                dst.write(chunk)
        os.unlink(tmp)
        return
    os.chmod(tmp, 0o666 & ~_umask())
    os.replace(tmp, target)


def _special(path: str | os.PathLike[str]) -> bool:
    """An existing target that is not a regular file (a device such as /dev/null, a FIFO)."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return False
    return not stat.S_ISREG(mode)


def write_output(path: str | os.PathLike[str], data: bytes | str) -> None:
    """Write ``data`` to ``path`` atomically (temporary file + rename), honouring the umask."""
    target = Path(path)
    payload = data.encode("utf-8") if isinstance(data, str) else data
    if _special(target):
        with open(target, "wb") as fh:
            fh.write(payload)
        return
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(payload)
        replace_output(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_with_plot(write: Callable[[], Any], plot: str | None, draw: Callable[[str], Any]) -> None:
    """Run ``write()`` (which writes the command's result) and, when ``plot`` is given, draw its plot.

    The plot is drawn first, by ``draw(path)`` into a temporary file next to ``plot``, and renamed
    into place only once the result is written: a failure in either leaves neither behind.
    """
    tmp_plot = _drawn(plot, draw) if plot else None
    try:
        write()
    except BaseException:
        if tmp_plot:
            Path(tmp_plot).unlink(missing_ok=True)
        raise
    if tmp_plot and plot:
        replace_output(tmp_plot, plot)


def _drawn(path: str, draw: Callable[[str], Any]) -> str:
    """``draw(tmp)`` into a temporary file next to ``path``; returns ``tmp`` (removed again on failure)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=target.suffix or ".png", dir=target.parent)
    os.close(fd)
    try:
        draw(tmp)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return tmp
