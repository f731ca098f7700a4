"""Fixtures of the pipeline tests (every tier): real redis-server, versitygw and Celery worker processes on 127.0.0.1."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from phasecat.testing.servers import RedisServer, VersityGW, pipeline_env
from tests.support.prereq import require_binary

if TYPE_CHECKING:
    from phasecat.testing.frames import FrameFactory


@pytest.fixture(scope="session")
def frame_factory() -> FrameFactory:
    from phasecat.testing.frames import FrameFactory  # the science stack, only where a test uses it

    return FrameFactory()


@pytest.fixture
def redis_server(tmp_path: Path) -> Iterator[RedisServer]:
    server = RedisServer(require_binary("redis-server"), tmp_path / "redis").start()
    yield server
    server.stop()


@pytest.fixture
def s3_server(tmp_path: Path) -> Iterator[VersityGW]:
    server = VersityGW(require_binary("versitygw"), tmp_path / "s3").start()
    yield server
    server.stop()


@pytest.fixture
def distributed_env(tmp_path: Path, redis_server: RedisServer, s3_server: VersityGW) -> dict[str, str]:
    """Redis broker and result backend, versitygw object store, SQLite job tables."""
    return pipeline_env(data_dir=tmp_path / "data", broker_url=redis_server.url,
                        result_backend=redis_server.url.replace("/0", "/1"), store_url=s3_server.url())


@pytest.fixture
def embedded_env(tmp_path: Path) -> dict[str, str]:
    """No server at all: every URL left to its embedded default under the data folder."""
    return pipeline_env(data_dir=tmp_path / "data")
