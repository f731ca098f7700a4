"""The object-store interface every store implements, its errors and result types, and the key and
checksum helpers they share.

:class:`ObjectStore` is create-only and checksum-verified: ``put_*`` never overwrites, ``get_verified``
refuses bytes that do not hash to what they were announced with.  The implementations live beside
this module (:mod:`.local`, :mod:`.s3`); :func:`~.factory.open_store` picks one.
"""

from __future__ import annotations

import hashlib
import json
import os
from abc import ABC, abstractmethod
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

from ..keys import frame_key

#: read size when streaming a file (hashing, local copies)
CHUNK = 1024 * 1024


class StoreError(Exception):
    """Base of every object-store error."""


class NotFound(StoreError):
    """The object does not exist."""

    def __init__(self, key: str, where: str) -> None:
        super().__init__(f"object {key!r} not found in {where}")
        self.key = key


class ChecksumMismatch(StoreError):
    """The bytes do not match the SHA-256 they were announced with (refused, nothing stored)."""


class StoreUnavailable(StoreError):
    """The store cannot be reached or answered 5xx: transient, retry later."""


class ObjectConflict(StoreError):
    """A different object already lives under this content-addressed key."""


@dataclass(frozen=True)
class PutResult:
    key: str
    sha256: str
    size: int
    created: bool  # False: the object was already there (a retried upload, nothing written)


@dataclass(frozen=True)
class ObjectInfo:
    key: str
    size: int
    sha256: str | None
    metadata: dict[str, str] = field(default_factory=dict)


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | os.PathLike[str]) -> tuple[str, int]:
    """(hex SHA-256, size in bytes) of a file, streamed."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while chunk := fh.read(CHUNK):
            h.update(chunk)
            size += len(chunk)
    return h.hexdigest(), size


def check_key(key: str) -> str:
    if not key or key.startswith("/") or any(part in {"", ".", ".."} for part in key.split("/")):
        raise ValueError(f"object key must be a relative path without empty, '.' or '..' parts, got {key!r}")
    return key


class ObjectStore(ABC):
    """Create-only, checksum-verified object storage."""

    #: human-readable location without secrets
    where: str

    @abstractmethod
    def put_bytes(
        self,
        key: str,
        data: bytes,
        *,
        sha256: str | None = None,
        content_type: str = "application/octet-stream",
        metadata: Mapping[str, str] | None = None,
    ) -> PutResult:
        """Create ``key`` with ``data`` unless it exists. ``sha256`` (when given) must match the bytes."""

    @abstractmethod
    def put_file(
        self,
        key: str,
        path: str | os.PathLike[str],
        *,
        sha256: str,
        content_type: str = "application/octet-stream",
        metadata: Mapping[str, str] | None = None,
    ) -> PutResult:
        """Create ``key`` from a file (multipart when large) unless it exists."""

    @abstractmethod
    def stat(self, key: str) -> ObjectInfo:
        """Size and SHA-256 of an object; :class:`NotFound` when missing."""

    @abstractmethod
    def get_bytes(self, key: str) -> bytes:
        """The object's bytes; :class:`NotFound` when missing."""

    @abstractmethod
    def list_keys(self, prefix: str = "") -> Iterator[str]:
        """Keys starting with ``prefix``, in lexical order."""

    @abstractmethod
    def delete(self, key: str) -> None:
        """Remove an object (administration and tests; the pipeline never deletes)."""

    def ping(self) -> None:
        """Raise :class:`StoreUnavailable` when the store cannot be reached."""
        self.list_keys("__ping__")

    def exists(self, key: str) -> bool:
        try:
            self.stat(key)
        except NotFound:
            return False
        return True

    def get_verified(self, key: str, sha256: str) -> bytes:
        """The object's bytes, refused with :class:`ChecksumMismatch` unless they hash to ``sha256``."""
        data = self.get_bytes(key)
        got = sha256_bytes(data)
        if got != sha256:
            raise ChecksumMismatch(f"object {key!r} in {self.where} hashes to {got}, expected {sha256}")
        return data

    def put_json(self, key: str, payload: Any, *, metadata: Mapping[str, str] | None = None) -> PutResult:
        """Create-only JSON object (canonical UTF-8)."""
        if hasattr(payload, "model_dump_json"):
            text = payload.model_dump_json()
        else:
            text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
        return self.put_bytes(key, text.encode("utf-8"), content_type="application/json", metadata=metadata)

    def get_json(self, key: str) -> Any:
        return json.loads(self.get_bytes(key))

    def put_frame(self, path: str | os.PathLike[str], *, sha256: str, metadata: Mapping[str, str] | None = None) -> PutResult:
        """Upload a frame under its content-addressed key."""
        return self.put_file(frame_key(sha256), path, sha256=sha256, metadata=metadata)
