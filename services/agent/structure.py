"""Is a RAW file whole? Judged by its own structure, not by how long it has been quiet.

Most RAW formats are TIFF containers (DNG, NEF, CR2, ARW, PEF, SRW, 3FR, ERF, MOS, …): a header, a chain
of IFDs, and for each image its strips or tiles, each an offset and a byte count.  A file is whole when
every IFD of the chain — and every SubIFD below it, where DNG keeps the full-resolution raw image — can
be read, and every strip and tile lies within the file's size.  ``tifffile`` walks the chain and the
SubIFDs and gives each image's offsets and byte counts; it does not refuse a cut-off chain (it logs a
warning and stops), so its warnings are collected and count as "not whole", and the offsets are
checked against the size here (tifffile reads data lazily and never compares them with the file's end).

Any other container (CR3, RAF, X3F, ORF, RW2…) is whole when LibRaw (``rawpy``) opens it and unpacks
its raw data.

:func:`structure_problem` returns ``None`` for a whole file, else a short reason.
"""

from __future__ import annotations

import logging
import os
from typing import Any

#: the first four bytes of a TIFF (classic or BigTIFF, either byte order)
TIFF_MAGIC = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")


class _Collect(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def tiff_problem(path: str | os.PathLike[str], size: int) -> str | None:
    """Why the TIFF at ``path`` (``size`` bytes) is not whole, or None (see the module doc)."""
    import tifffile

    tiff_log = logging.getLogger("tifffile")
    collect = _Collect()
    tiff_log.addHandler(collect)
    try:
        with tifffile.TiffFile(os.fspath(path)) as tif:
            stack: list[Any] = list(tif.pages)  # walks the whole IFD chain
            if not stack:
                return "no IFD"
            while stack:
                page = stack.pop()
                for offset, count in zip(page.dataoffsets, page.databytecounts, strict=False):
                    if offset + count > size:
                        return (f"IFD at byte {page.offset}: image data at {offset}+{count} lies beyond the "
                                f"file's {size} bytes")
                sub = page.pages  # the SubIFDs (a DNG's raw image), None when there are none
                if sub is not None:
                    stack.extend(sub)
    except Exception as exc:  # noqa: BLE001 - a cut-off header or IFD reads as any error
        return f"TIFF structure unreadable: {type(exc).__name__}: {exc}"
    finally:
        tiff_log.removeHandler(collect)
    if collect.messages:
        return f"TIFF structure incomplete: {collect.messages[0]}"
    return None


def libraw_problem(path: str | os.PathLike[str]) -> str | None:
    """Why LibRaw cannot open and unpack ``path``, or None."""
    import rawpy

    try:
        with rawpy.imread(os.fspath(path)) as raw:
            raw.raw_image_visible  # noqa: B018 - the property unpacks the raw data
    except Exception as exc:  # noqa: BLE001 - LibRawError and its kin, I/O errors
        return f"LibRaw cannot read it: {type(exc).__name__}: {exc}"
    return None


def structure_problem(path: str | os.PathLike[str]) -> str | None:
    """None when the file at ``path`` is whole by its own structure, else why not (module doc)."""
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as fh:
            head = fh.read(4)
    except OSError as exc:
        return f"cannot read it: {exc}"
    if size == 0:
        return "empty"
    if head in TIFF_MAGIC:
        return tiff_problem(path, size)
    return libraw_problem(path)


__all__ = ["TIFF_MAGIC", "libraw_problem", "structure_problem", "tiff_problem"]
