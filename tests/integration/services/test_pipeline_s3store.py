"""S3Store against a real S3 server (versitygw): create-only, server-verified checksums, multipart."""

from __future__ import annotations

import base64
import hashlib
from pathlib import Path

import numpy as np
import pytest

from phasecat.services.keys import frame_key
from phasecat.services.stores import ChecksumMismatch, NotFound, StoreUnavailable
from phasecat.services.stores.s3 import S3Store
from phasecat.testing.servers import VersityGW

pytestmark = [pytest.mark.integration]

MiB = 1024 * 1024


def test_create_only_and_retried_upload_is_a_noop(s3_server: VersityGW, tmp_path: Path) -> None:
    store = S3Store(s3_server.url())
    data = np.random.default_rng(1).bytes(300_000)
    sha = hashlib.sha256(data).hexdigest()
    path = tmp_path / "f.dng"
    path.write_bytes(data)
    first = store.put_frame(path, sha256=sha, metadata={"filename": "f.dng"})
    again = store.put_frame(path, sha256=sha)
    assert first.created and not again.created
    assert list(store.list_keys("frames/")) == [frame_key(sha)]
    info = store.stat(frame_key(sha))
    assert info.size == len(data) and info.sha256 == sha and info.metadata["filename"] == "f.dng"
    assert store.get_verified(frame_key(sha), sha) == data
    # the server keeps the SHA-256 it verified on upload
    head = store.client._execute("HEAD", store.loc.bucket, frame_key(sha), headers={"x-amz-checksum-mode": "ENABLED"})
    assert head.headers.get("x-amz-checksum-sha256") == base64.b64encode(bytes.fromhex(sha)).decode()
    # conditional create: the server itself refuses to overwrite (If-None-Match: *)
    from minio.error import S3Error

    with pytest.raises(S3Error) as err:
        store.client._put_object(store.loc.bucket, frame_key(sha), b"other", {"If-None-Match": "*"})
    assert err.value.code == "PreconditionFailed"
    assert store.get_bytes(frame_key(sha)) == data


def test_server_refuses_bytes_that_do_not_match_the_checksum(s3_server: VersityGW) -> None:
    store = S3Store(s3_server.url())
    store.ensure_bucket()
    wrong = base64.b64encode(hashlib.sha256(b"what we meant to send").digest()).decode()
    with pytest.raises(ChecksumMismatch, match="BadDigest"):
        store._call("k", store.client._put_object, store.loc.bucket, "frames/00/k", b"what arrived",
                    {"x-amz-checksum-sha256": wrong, "If-None-Match": "*"})
    with pytest.raises(NotFound):
        store.stat("frames/00/k")


def test_large_frames_go_multipart(s3_server: VersityGW, tmp_path: Path) -> None:
    store = S3Store(s3_server.url(), multipart_threshold=5 * MiB, part_size=5 * MiB)
    data = np.random.default_rng(2).bytes(11 * MiB + 123)
    sha = hashlib.sha256(data).hexdigest()
    path = tmp_path / "big.dng"
    path.write_bytes(data)
    put = store.put_frame(path, sha256=sha)
    assert put.created and put.size == len(data)
    st = store.client.stat_object(store.loc.bucket, frame_key(sha))
    assert st.etag.endswith("-3"), f"three parts, got ETag {st.etag}"
    assert store.stat(frame_key(sha)).sha256 == sha
    assert store.get_verified(frame_key(sha), sha) == data
    assert not store.put_frame(path, sha256=sha).created
    # the file changed after it was hashed: refused, nothing stored
    path.write_bytes(data[:-1] + b"!")
    with pytest.raises(ChecksumMismatch):
        store.put_file("frames/ff/changed", path, sha256=sha)
    assert not store.exists("frames/ff/changed")


def test_missing_object_and_unreachable_server(s3_server: VersityGW) -> None:
    store = S3Store(s3_server.url())
    with pytest.raises(NotFound, match="not found"):
        store.get_bytes("results/extraction/none.json")
    s3_server.stop()
    with pytest.raises(StoreUnavailable):
        S3Store(s3_server.url(), timeout_s=1).ping()
