"""What every test tier shares: ``require(cond, reason)`` / ``require_binary(name)`` (skip locally,
fail under ``CI=true``), the ``opencl_device`` fixture, and the fixtures of ``tests/support``.

Tiers by folder: ``tests/unit`` (no servers, fast: ``make test-fast``), ``tests/integration`` (real
Redis, S3, PostgreSQL, Celery workers, the catalogue server), ``tests/system`` (end to end).
"""

from __future__ import annotations

from tests.support.opencl import opencl_device
from tests.support.prereq import IN_CI, require, require_binary

__all__ = ["IN_CI", "opencl_device", "require", "require_binary"]

# servers, databases and synthetic frame sets as fixtures (their heavy imports happen when one is used)
pytest_plugins = ["tests.support.pipeline_fixtures", "tests.support.catalogue_fixtures"]
