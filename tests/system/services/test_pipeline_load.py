"""A bounded load test: 30 frame sets through 2 worker processes, none lost, none duplicated.

The 200-set run with throughput and per-stage latency is ``python -m bench.bench_pipeline``
(docs/benchmarks/pipeline.md); no timing is asserted here.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from phasecat.testing.frames import FrameFactory
from phasecat.testing.load import run_load
from tests.conftest import require_binary

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_thirty_sets_through_two_workers(tmp_path: Path, frame_factory: FrameFactory) -> None:
    r = run_load(tmp_path, redis_bin=require_binary("redis-server"), vgw_bin=require_binary("versitygw"),
                 n_sets=30, n_workers=2, timeout_s=240, factory=frame_factory)
    assert (r.done, r.failed) == (30, 0)
    assert r.frames_stored == r.frames_expected == 60, "every frame stored"
    assert r.duplicate_uploads == 0, "no frame uploaded twice, no stray object"
    assert r.results == 30, "exactly one result per set"
    assert all(len(v) == 30 for v in r.latency_s.values())
    assert all(x >= 0 for v in r.latency_s.values() for x in v), "stages happen in order"
