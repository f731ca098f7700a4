"""The idempotent step every stored use case shares: find the stored result, or compute and store it.

A result lives create-only under ``results/<kind>/<key>.json`` (:func:`~..keys.result_object_key`), so a
redelivered task, a repeated request or a concurrent twin all end with the one stored result.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from pydantic import BaseModel

from .. import metrics
from ..keys import ResultKind, result_object_key
from ..stores import ObjectStore

M = TypeVar("M", bound=BaseModel)


def reuse_or_compute(
    store: ObjectStore,
    kind: ResultKind,
    key: str,
    model: type[M],
    compute: Callable[[], M],
    *,
    metadata: dict[str, str] | None = None,
) -> tuple[M, bool]:
    """The stored result of ``kind`` under ``key``, or ``compute()`` stored create-only; counted.

    Returns ``(result, created)``.  When a concurrent twin stored its result first, that one stands
    (``created`` is False) — every task is idempotent through this one step.
    """
    obj = result_object_key(kind, key)
    if store.exists(obj):
        metrics.RESULTS_REUSED.labels(kind).inc()
        return model.model_validate_json(store.get_bytes(obj)), False
    result = compute()
    put = store.put_json(obj, result, metadata={"kind": f"{kind}_result", **(metadata or {})})
    if put.created:
        metrics.RESULTS_WRITTEN.labels(kind).inc()
        return result, True
    metrics.RESULTS_REUSED.labels(kind).inc()
    return model.model_validate_json(store.get_bytes(obj)), False
