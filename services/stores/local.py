"""The local-disk store (embedded mode and tests): objects as files under one root directory."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path

from ..keys import FRAME_PREFIX
from .base import (
    CHUNK,
    ChecksumMismatch,
    NotFound,
    ObjectConflict,
    ObjectInfo,
    ObjectStore,
    PutResult,
    StoreUnavailable,
    check_key,
)


class LocalStore(ObjectStore):
    """Objects as files under a root directory; metadata in a ``.meta.json`` sidecar.

    Create-only through ``os.link`` of a fully written, fsynced temporary file:
    the link fails if the name exists, so two writers never overwrite each other
    and a reader never sees a partial object.
    """

    META_SUFFIX = ".meta.json"

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root).absolute()
        self.root.mkdir(parents=True, exist_ok=True)
        self.where = f"file://{self.root}"

    def _path(self, key: str) -> Path:
        return self.root / check_key(key)

    def _write(self, key: str, chunks: Iterator[bytes], sha256: str | None, metadata: Mapping[str, str] | None) -> PutResult:
        final = self._path(key)
        if final.exists():
            return self._existing(key, sha256)
        final.parent.mkdir(parents=True, exist_ok=True)
        h = hashlib.sha256()
        size = 0
        fd, tmp = tempfile.mkstemp(dir=final.parent, prefix=".tmp-", suffix=".part")
        try:
            with os.fdopen(fd, "wb") as fh:
                for chunk in chunks:
                    h.update(chunk)
                    size += len(chunk)
                    fh.write(chunk)
                fh.flush()
                os.fsync(fh.fileno())
            digest = h.hexdigest()
            if sha256 is not None and digest != sha256:
                raise ChecksumMismatch(f"bytes for {key!r} hash to {digest}, announced {sha256}; nothing stored")
            meta = {"sha256": digest, "size": size, "metadata": dict(metadata or {})}
            meta_path = final.with_name(final.name + self.META_SUFFIX)
            meta_tmp = Path(tmp + ".meta")
            meta_tmp.write_text(json.dumps(meta, sort_keys=True), encoding="utf-8")
            try:
                os.link(tmp, final)
            except FileExistsError:
                meta_tmp.unlink(missing_ok=True)
                return self._existing(key, digest)
            os.replace(meta_tmp, meta_path)
            return PutResult(key=key, sha256=digest, size=size, created=True)
        finally:
            Path(tmp).unlink(missing_ok=True)

    def _existing(self, key: str, sha256: str | None) -> PutResult:
        info = self.stat(key)
        if sha256 is not None and info.sha256 is not None and info.sha256 != sha256 and key.startswith(FRAME_PREFIX):
            raise ObjectConflict(f"{key!r} in {self.where} holds {info.sha256}, not {sha256}")
        return PutResult(key=key, sha256=info.sha256 or "", size=info.size, created=False)

    def put_bytes(self, key, data, *, sha256=None, content_type="application/octet-stream", metadata=None):  # type: ignore[no-untyped-def]
        return self._write(key, iter([bytes(data)]), sha256, metadata)

    def put_file(self, key, path, *, sha256, content_type="application/octet-stream", metadata=None):  # type: ignore[no-untyped-def]
        def chunks() -> Iterator[bytes]:
            with open(path, "rb") as fh:
                while chunk := fh.read(CHUNK):
                    yield chunk

        return self._write(key, chunks(), sha256, metadata)

    def stat(self, key: str) -> ObjectInfo:
        path = self._path(key)
        try:
            size = path.stat().st_size
        except FileNotFoundError:
            raise NotFound(key, self.where) from None
        meta_path = path.with_name(path.name + self.META_SUFFIX)
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
        except (FileNotFoundError, ValueError):
            meta = {}
        return ObjectInfo(key=key, size=size, sha256=meta.get("sha256"), metadata=meta.get("metadata", {}))

    def get_bytes(self, key: str) -> bytes:
        try:
            return self._path(key).read_bytes()
        except FileNotFoundError:
            raise NotFound(key, self.where) from None

    def list_keys(self, prefix: str = "") -> Iterator[str]:
        keys = []
        for dirpath, _dirs, files in os.walk(self.root):
            for name in files:
                if name.endswith(self.META_SUFFIX) or name.startswith(".tmp-"):
                    continue
                key = str(Path(dirpath, name).relative_to(self.root))
                if key.startswith(prefix):
                    keys.append(key)
        return iter(sorted(keys))

    def delete(self, key: str) -> None:
        path = self._path(key)
        path.unlink(missing_ok=True)
        path.with_name(path.name + self.META_SUFFIX).unlink(missing_ok=True)

    def ping(self) -> None:
        if not self.root.is_dir():
            raise StoreUnavailable(f"{self.where} is not a directory")
