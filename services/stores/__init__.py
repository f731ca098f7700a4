"""Object storage behind one interface: the interface and its errors (:mod:`.base`), a local
directory (:mod:`.local`, embedded), S3 (:mod:`.s3`), and :func:`open_store` (:mod:`.factory`), which
picks one from a URL or the settings.

Every write is **create-only** and carries a checksum the server verifies:

* frames are content-addressed (:func:`~phasecat.services.keys.frame_key` = ``frames/ab/abcdef…``,
  the SHA-256 of the bytes), so a retried upload of the same bytes is a no-op;
* results are keyed by their idempotency key (``ExtractionRequest.result_key``),
  so a redelivered task finds the first result and writes nothing new.

S3 writes send ``If-None-Match: *`` (conditional create) *and* check first with
a HEAD, so servers without conditional writes are still safe for
content-addressed keys; ``x-amz-checksum-sha256`` makes the server recompute
the digest and refuse a corrupted body (``BadDigest``). Large files go
multipart with one checksum per part; the minio SDK's ``put_object`` aborts a
multipart upload on any error, so a failed upload restarts the whole file
(docs/pipeline.md, "What the agent guarantees"). The full SHA-256 is kept in the ``x-amz-meta-sha256``
metadata because multipart ETags and checksums are not digests of the object.

This package's namespace is the interface, the local store and the factory; :class:`~.s3.S3Store`
is imported from :mod:`.s3` by whoever needs it by name (the factory loads it only for ``s3://``).
"""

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
    sha256_file,
)
from .factory import open_store
from .local import LocalStore

__all__ = [
    "ChecksumMismatch",
    "LocalStore",
    "NotFound",
    "ObjectConflict",
    "ObjectInfo",
    "ObjectStore",
    "PutResult",
    "StoreError",
    "StoreUnavailable",
    "check_key",
    "open_store",
    "sha256_bytes",
    "sha256_file",
]
