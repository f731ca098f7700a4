"""The one store factory: a ``file://`` or ``s3://`` URL, or the settings' ``store`` section."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .base import ObjectStore
from .local import LocalStore

if TYPE_CHECKING:
    from ..config import PhasecatSettings


def open_store(target: str | PhasecatSettings, **kwargs: Any) -> ObjectStore:
    """The one store factory: ``file:///path`` or ``s3://…`` (a URL, or the settings' store section)."""
    if not isinstance(target, str):
        st = target.store
        target, kwargs = st.url, {
            "multipart_threshold": st.multipart_threshold_bytes, "part_size": st.multipart_part_bytes,
            "timeout_s": st.timeout_s, "retries": st.retries,
            **kwargs,
        }
    if target.startswith("file://"):
        return LocalStore(target.removeprefix("file://"))
    if target.startswith("s3://"):
        from .s3 import S3Store  # the minio SDK and urllib3 load only for an S3 store

        return S3Store(target, **kwargs)
    raise ValueError(f"store URL must start with file:// or s3://, got {target.split('://')[0]!r}")
