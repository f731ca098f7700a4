"""The multi-host fault rig (``make chaos``) at a short scale: every fault, every frame set exactly once.

Runs ``python -m phasecat.testing.chaos`` (network namespaces, so root) with the durations scaled down
(``--scale 0.1``: the worker partition holds 6 s, the rig partition 12 s, the visibility timeout is 20 s)
and fewer frame sets per campaign than ``make chaos`` (12, over two rigs), then checks each fault's row
of the report: nothing duplicated, nothing lost, every set done or failed, every set done after
``phasecat requeue``, and as many catalogue versions through the HTTP API as sets done.
Select it with ``-m chaos``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from phasecat.services.worker.app import restore_interval_s
from phasecat.testing.chaos_faults import FAULTS, UNRECOVERED
from phasecat.testing.netns import available
from tests.conftest import require, require_binary

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.chaos]

SCALE = "0.1"
SETS = "12"


def test_every_fault_leaves_every_set_done_exactly_once(tmp_path: Path) -> None:
    require(shutil.which("ip") is not None, "iproute2's ip not found")
    why = available()
    require(why is None, why or "")
    for name in ("redis-server", "versitygw"):
        require_binary(name)
    report = tmp_path / "chaos-report.json"
    env = dict(os.environ, PHASECAT_CHAOS_KEEP_LOGS=str(tmp_path / "logs"))
    proc = subprocess.run([sys.executable, "-m", "phasecat.testing.chaos", "--scale", SCALE, "--sets", SETS,
                           "--report", str(report)], env=env, capture_output=True, text=True, timeout=570,
                          check=False)
    assert report.exists(), proc.stdout[-3000:] + proc.stderr[-3000:]
    data = json.loads(report.read_text())
    rows = {r["fault"]: r for r in data["rows"]}
    assert sorted(rows) == sorted(FAULTS), proc.stdout[-3000:] + proc.stderr[-3000:]
    for name, r in rows.items():
        assert r["duplicates"] == 0 and r["lost"] == 0 and r["reuploads"] == 0, r
        assert r["versions_via_api"] == r["done_after_requeue"], r
        if name in UNRECOVERED:
            # sets the broker forgot stay queued; everything else finished, nothing twice
            assert r["done_after_requeue"] + r["stuck"] == r["submitted"], r
            continue
        assert r["stuck"] == 0 and r["done"] + r["failed"] == r["submitted"] == int(SETS), r
        assert r["done_after_requeue"] == r["submitted"], r
    # a killed worker's set runs again within the visibility timeout plus one sweep for unacknowledged tasks
    kill = rows["worker-kill"]
    assert kill["redelivery_s"] is not None
    vt = data["visibility_timeout_s"]
    assert kill["redelivery_s"] <= vt + restore_interval_s(vt) + 5, kill
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
