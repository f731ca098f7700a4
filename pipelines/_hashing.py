"""SHA-256 of input files, for the provenance the calibrations and synthetic frame sets record."""

from __future__ import annotations

import hashlib
import os


def file_sha256(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of the file's bytes, read in 1 MiB chunks (``OSError`` when it cannot be read)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def file_sha256_or_none(path: str | os.PathLike[str]) -> str | None:
    """:func:`file_sha256`, or None when the file cannot be read: provenance then names no hash."""
    try:
        return file_sha256(path)
    except (OSError, TypeError):
        return None
