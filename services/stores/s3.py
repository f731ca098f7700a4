"""The S3 store through the minio SDK: any S3 server (versitygw, MinIO, Ceph RGW, AWS S3).

Writes send ``If-None-Match: *`` and ``x-amz-checksum-sha256``; large files go multipart with one
checksum per part (the package docstring, :mod:`phasecat.services.stores`, states the guarantees).
Only :func:`~.factory.open_store` of an ``s3://`` URL imports this module, so the minio SDK and
urllib3 load only where an S3 store is used.
"""

from __future__ import annotations

import base64
import hashlib
import io
import logging
import os
import threading
from collections.abc import Iterator, Mapping
from typing import Any, BinaryIO
from xml.etree.ElementTree import Element, SubElement, tostring

import urllib3
from minio import Minio
from minio.error import MinioException, S3Error, ServerError

from ..keys import FRAME_PREFIX
from ..urls import parse_s3_url
from .base import (
    ChecksumMismatch,
    NotFound,
    ObjectConflict,
    ObjectInfo,
    ObjectStore,
    PutResult,
    StoreError,
    StoreUnavailable,
    check_key,
    sha256_bytes,
)

log = logging.getLogger(__name__)


def _b64(digest: bytes) -> str:
    return base64.b64encode(digest).decode("ascii")


class S3Store(ObjectStore):
    """S3 through the minio SDK: any S3 server (versitygw, MinIO, Ceph RGW, AWS S3)."""

    TRANSIENT_CODES = frozenset({"SlowDown", "ServiceUnavailable", "InternalError", "RequestTimeout", "XMinioServerNotInitialized"})

    def __init__(
        self,
        url: str,
        *,
        multipart_threshold: int = 64 * 1024 * 1024,
        part_size: int = 16 * 1024 * 1024,
        timeout_s: float = 10.0,
        retries: int = 1,
        create_bucket: bool = True,
    ) -> None:
        self.loc = parse_s3_url(url)
        self.where = self.loc.redacted()
        self.multipart_threshold = max(multipart_threshold, 5 * 1024 * 1024)
        self.part_size = max(part_size, 5 * 1024 * 1024)
        http = urllib3.PoolManager(
            timeout=urllib3.Timeout(connect=timeout_s, read=timeout_s * 3),
            maxsize=8,
            # bounded: a silent server costs at most (retries + 1) read timeouts, then StoreUnavailable and the
            # task's own backoff over its retry horizon takes over
            retries=urllib3.Retry(total=retries, connect=retries, read=retries, backoff_factor=0.2,
                                  status_forcelist=[502, 503, 504]),
        )
        self.client = Minio(
            self.loc.endpoint,
            access_key=self.loc.access_key,
            secret_key=self.loc.secret_key,
            secure=self.loc.secure,
            region=self.loc.region,
            http_client=http,
        )
        self._bucket_checked = not create_bucket
        self._lock = threading.Lock()

    # -- helpers

    def _k(self, key: str) -> str:
        check_key(key)
        return f"{self.loc.prefix}/{key}" if self.loc.prefix else key

    def _translate(self, exc: BaseException, key: str | None = None) -> BaseException:
        if isinstance(exc, StoreError):
            return exc
        if isinstance(exc, S3Error):
            if exc.code in {"NoSuchKey", "NoSuchObject", "NoSuchBucket"}:
                return NotFound(key or "?", self.where)
            if exc.code in {"BadDigest", "XAmzContentChecksumMismatch", "InvalidDigest"}:
                return ChecksumMismatch(f"{self.where} refused {key!r}: {exc.code} (checksum did not match the bytes)")
            if exc.code in self.TRANSIENT_CODES:
                return StoreUnavailable(f"{self.where}: {exc.code}")
            return StoreError(f"{self.where} {key!r}: {exc.code}: {exc.message}")
        if isinstance(exc, ServerError):
            return StoreUnavailable(f"{self.where} answered HTTP {exc.status_code}")
        if isinstance(exc, MinioException):
            return StoreError(f"{self.where}: {exc}")
        if isinstance(exc, OSError) or type(exc).__module__.startswith("urllib3"):
            return StoreUnavailable(f"{self.where} unreachable: {type(exc).__name__}: {exc}")
        return exc

    def _call(self, key: str | None, fn: Any, *args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except Exception as exc:
            translated = self._translate(exc, key)
            if translated is exc:
                raise
            raise translated from exc

    def ensure_bucket(self) -> None:
        with self._lock:
            if self._bucket_checked:
                return
            if not self._call(None, self.client.bucket_exists, self.loc.bucket):
                try:
                    self._call(None, self.client.make_bucket, self.loc.bucket)
                except StoreError as exc:
                    if "BucketAlreadyOwnedByYou" not in str(exc) and "BucketAlreadyExists" not in str(exc):
                        raise
            self._bucket_checked = True

    def _headers(self, sha256: str, content_type: str, metadata: Mapping[str, str] | None) -> dict[str, str]:
        headers = {"Content-Type": content_type, "If-None-Match": "*", "x-amz-meta-sha256": sha256}
        for name, value in (metadata or {}).items():
            safe = "".join(c if c.isalnum() or c == "-" else "-" for c in name.lower())
            headers[f"x-amz-meta-{safe}"] = str(value).encode("ascii", "backslashreplace").decode("ascii")
        return headers

    def _already(self, key: str, sha256: str) -> PutResult | None:
        try:
            info = self.stat(key)
        except NotFound:
            return None
        if info.sha256 is not None and info.sha256 != sha256 and key.startswith(FRAME_PREFIX):
            raise ObjectConflict(f"{key!r} in {self.where} holds {info.sha256}, not {sha256}")
        return PutResult(key=key, sha256=info.sha256 or sha256, size=info.size, created=False)

    def _single_put(self, key: str, data: bytes, sha256: str, headers: dict[str, str]) -> PutResult:
        digest = hashlib.sha256(data).digest()
        if digest.hex() != sha256:
            raise ChecksumMismatch(f"bytes for {key!r} hash to {digest.hex()}, announced {sha256}; nothing sent")
        # The announced checksum is what the server verifies; the bytes are those we send.
        headers = dict(headers, **{"x-amz-checksum-sha256": _b64(bytes.fromhex(sha256))})
        try:
            result = self.client._put_object(self.loc.bucket, self._k(key), data, dict(headers))
        except S3Error as exc:
            if exc.code == "PreconditionFailed":
                existing = self._already(key, sha256)
                if existing is not None:
                    return existing
            raise self._translate(exc, key) from exc
        except Exception as exc:
            raise self._translate(exc, key) from exc
        echoed = result.http_headers.get("x-amz-checksum-sha256")
        if echoed is not None and echoed != headers["x-amz-checksum-sha256"]:
            raise ChecksumMismatch(f"{self.where} stored {key!r} with checksum {echoed}, sent {headers['x-amz-checksum-sha256']}")
        return PutResult(key=key, sha256=sha256, size=len(data), created=True)

    def _multipart_put(self, key: str, fh: BinaryIO, size: int, sha256: str, headers: dict[str, str]) -> PutResult:
        object_name = self._k(key)
        create_headers = {k: v for k, v in headers.items() if k != "If-None-Match"}
        create_headers["x-amz-checksum-algorithm"] = "SHA256"
        upload_id = self._call(key, self.client._create_multipart_upload, self.loc.bucket, object_name, create_headers)
        full = hashlib.sha256()
        parts: list[tuple[int, str, str]] = []
        try:
            number = 0
            while True:
                chunk = fh.read(self.part_size)
                if not chunk:
                    break
                number += 1
                full.update(chunk)
                checksum = _b64(hashlib.sha256(chunk).digest())
                resp = self._call(
                    key,
                    self.client._execute,
                    "PUT",
                    self.loc.bucket,
                    object_name,
                    body=chunk,
                    headers={"x-amz-checksum-sha256": checksum},
                    query_params={"partNumber": str(number), "uploadId": upload_id},
                    no_body_trace=True,
                )
                parts.append((number, resp.headers.get("etag", "").replace('"', ""), checksum))
            if full.hexdigest() != sha256:
                raise ChecksumMismatch(f"file for {key!r} hashes to {full.hexdigest()} now, announced {sha256}")
            root = Element("CompleteMultipartUpload")
            for number, etag, checksum in parts:
                tag = SubElement(root, "Part")
                SubElement(tag, "PartNumber").text = str(number)
                SubElement(tag, "ETag").text = f'"{etag}"'
                SubElement(tag, "ChecksumSHA256").text = checksum
            try:
                self.client._execute(
                    "POST",
                    self.loc.bucket,
                    object_name,
                    body=tostring(root),
                    headers={"Content-Type": "application/xml", "If-None-Match": "*"},
                    query_params={"uploadId": upload_id},
                )
            except S3Error as exc:
                if exc.code == "PreconditionFailed":
                    self._abort(object_name, upload_id)
                    existing = self._already(key, sha256)
                    if existing is not None:
                        return existing
                raise
        except BaseException as exc:
            self._abort(object_name, upload_id)
            translated = self._translate(exc, key) if isinstance(exc, Exception) else exc
            if translated is exc:
                raise
            raise translated from exc
        return PutResult(key=key, sha256=sha256, size=size, created=True)

    def _abort(self, object_name: str, upload_id: str) -> None:
        try:
            self.client._abort_multipart_upload(self.loc.bucket, object_name, upload_id)
        except Exception:  # the server may already have dropped it; a stale upload only costs space
            log.debug("abort of multipart upload %s failed", upload_id, exc_info=True)

    # -- interface

    def put_bytes(self, key, data, *, sha256=None, content_type="application/octet-stream", metadata=None):  # type: ignore[no-untyped-def]
        self.ensure_bucket()
        data = bytes(data)
        digest = sha256 or sha256_bytes(data)
        existing = self._already(key, digest)
        if existing is not None:
            return existing
        headers = self._headers(digest, content_type, metadata)
        if len(data) >= self.multipart_threshold:
            return self._multipart_put(key, io.BytesIO(data), len(data), digest, headers)
        return self._single_put(key, data, digest, headers)

    def put_file(self, key, path, *, sha256, content_type="application/octet-stream", metadata=None):  # type: ignore[no-untyped-def]
        self.ensure_bucket()
        existing = self._already(key, sha256)
        if existing is not None:
            return existing
        headers = self._headers(sha256, content_type, metadata)
        size = os.path.getsize(path)
        with open(path, "rb") as fh:
            if size >= self.multipart_threshold:
                return self._multipart_put(key, fh, size, sha256, headers)
            return self._single_put(key, fh.read(), sha256, headers)

    def stat(self, key: str) -> ObjectInfo:
        st = self._call(key, self.client.stat_object, self.loc.bucket, self._k(key))
        meta = {k.lower(): v for k, v in (st.metadata or {}).items()}
        user = {k.removeprefix("x-amz-meta-"): v for k, v in meta.items() if k.startswith("x-amz-meta-")}
        return ObjectInfo(key=key, size=int(st.size or 0), sha256=user.get("sha256"), metadata=user)

    def get_bytes(self, key: str) -> bytes:
        resp = self._call(key, self.client.get_object, self.loc.bucket, self._k(key))
        try:
            return bytes(resp.read())
        except Exception as exc:
            raise self._translate(exc, key) from exc
        finally:
            resp.close()
            resp.release_conn()

    def list_keys(self, prefix: str = "") -> Iterator[str]:
        full = f"{self.loc.prefix}/{prefix}" if self.loc.prefix else prefix
        strip = len(self.loc.prefix) + 1 if self.loc.prefix else 0
        objects = self._call(None, lambda: list(self.client.list_objects(self.loc.bucket, prefix=full, recursive=True)))
        return iter(sorted(o.object_name[strip:] for o in objects if o.object_name))

    def delete(self, key: str) -> None:
        self._call(key, self.client.remove_object, self.loc.bucket, self._k(key))

    def ping(self) -> None:
        self._call(None, self.client.bucket_exists, self.loc.bucket)
