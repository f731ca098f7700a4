"""``require(...)`` replaces ``pytest.skip`` for missing services, devices and packages: under
``CI=true`` a missing dependency is a failure, never a skip, because ``.ci/run`` is responsible for
installing it.  ``tests/conftest.py`` re-exports these for every tier."""

from __future__ import annotations

import os
import shutil

import pytest

IN_CI = os.environ.get("CI", "").lower() in {"1", "true", "yes"}


def require(condition: bool, reason: str) -> None:
    """Skip locally, fail in CI, when a prerequisite is missing."""
    if condition:
        return
    if IN_CI:
        pytest.fail(f"missing prerequisite in CI: {reason}", pytrace=False)
    pytest.skip(reason)


def require_binary(name: str) -> str:
    path = shutil.which(name) or (os.path.expanduser(f"~/go/bin/{name}") if name == "versitygw" else None)
    if path and not os.path.exists(path):
        path = None
    require(path is not None, f"executable {name!r} not found on PATH")
    assert path is not None
    return path
