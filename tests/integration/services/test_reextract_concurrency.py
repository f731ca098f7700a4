"""Two ``reextract`` runs at once, in two real processes, on the same job tables (SQLite and PostgreSQL).

Each item is taken by exactly one run (``INSERT … ON CONFLICT DO NOTHING``, or a compare-and-swap on an
existing row): its task is sent once, the other run reports it as planned elsewhere, and neither run
raises ``IntegrityError``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from datetime import timedelta
from pathlib import Path

import pytest

from phasecat import schemas as s
from phasecat.services.embedded import embedded_settings
from phasecat.services.jobs import JobStore, State
from phasecat.services.keys import request_object_key
from phasecat.services.reextract import CLAIM_STALE_S, ItemStore, ReextractItemRow
from phasecat.services.stores import open_store

pytestmark = pytest.mark.integration

N_SETS = 12

# One run of plan_and_submit: waits for the start signal, records every task it sends (one line each).
RUN = r"""
import json, sys, time
from types import SimpleNamespace
from pathlib import Path
from phasecat.schemas import EstimatorMethod
from phasecat.services.embedded import embedded_settings
from phasecat.services.jobs import JobStore
from phasecat.services.reextract import plan_and_submit
from phasecat.services.stores import open_store

data, url, sent, go = sys.argv[1:5]
settings = embedded_settings(data, database={"url": url})

class NoCatalogue:
    def result_versions(self, medium, result_key):
        return SimpleNamespace(versions=[])

def send(request, task_id):
    time.sleep(0.02)  # a broker's round trip: the two runs interleave
    with open(sent, "a", encoding="utf-8") as f:
        f.write(task_id + "\n")

while not Path(go).exists():
    time.sleep(0.005)
report = plan_and_submit(settings, store=open_store(settings), jobs=JobStore(url), send=send,
                         method=EstimatorMethod.EXACT, catalogue=NoCatalogue())
print(json.dumps(report.as_dict()))
"""


def _archive(data: Path, url: str) -> None:
    """N_SETS frame sets in state done, each with its archived extraction request."""
    settings = embedded_settings(data, database={"url": url})
    store, jobs = open_store(settings), JobStore(url)
    ItemStore(url)  # the tables exist before the two runs start
    cal = s.RigCalibration(rig_id="r", depth_mm=50, pixel_pitch_mm=0.1)
    for i in range(N_SETS):
        fsid = f"set-{i:02d}"
        frame = s.FrameRef(sha256=f"{i:02x}" * 32, object_key=f"frames/{i}", size_bytes=10, rig_id="r",
                           medium="milk", campaign="c")
        request = s.ExtractionRequest(frame_set_id=fsid, medium="milk", campaign="c", frames=[frame], calibration=cal)
        key = request.result_key("extract-0.0.1")
        store.put_json(request_object_key(key), request.model_dump(mode="json"))
        jobs.ensure_set(fsid, campaign="c", medium="milk", rig_id="r", frames_expected=1)
        assert jobs.advance(fsid, State.DONE, result_key=key)


def _two_runs_at_once(tmp_path: Path, url: str) -> tuple[list[dict[str, object]], list[str]]:
    data, sent, go = tmp_path / "data", tmp_path / "sent.txt", tmp_path / "go"
    _archive(data, url)
    procs = [subprocess.Popen([sys.executable, "-c", RUN, str(data), url, str(sent), str(go)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    time.sleep(2.0)  # both imported and polling
    go.touch()
    reports = []
    for p in procs:
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0 and "Traceback" not in err, err
        reports.append(json.loads(out))
    assert sent.exists(), reports
    return reports, sent.read_text(encoding="utf-8").split()


def test_two_concurrent_runs_send_each_task_once(tmp_path: Path, db_url: str) -> None:
    reports, sent = _two_runs_at_once(tmp_path, db_url)
    assert len(sent) == N_SETS and len(set(sent)) == N_SETS, sent  # every task once, none twice
    assert sum(int(r["submitted"]) for r in reports) == N_SETS, reports  # type: ignore[call-overload]
    assert sum(int(r["elsewhere"]) for r in reports) == N_SETS, reports  # type: ignore[call-overload]
    assert all(int(r["failed"]) == 0 for r in reports), reports  # type: ignore[call-overload]
    elsewhere = [d for r in reports for d in r["detail"] if d["action"] == "elsewhere"]  # type: ignore[attr-defined]
    assert all("by another run" in d["reason"] for d in elsewhere), elsewhere
    assert ItemStore(db_url).counts()["submitted"] == N_SETS


def test_a_claim_is_taken_once_and_a_stale_one_again(db_url: str) -> None:
    items = ItemStore(db_url)
    fields = {"source_frame_set_id": "a", "frame_set_id": "a~rx-1", "campaign": "c", "medium": "milk"}
    assert items.claim("k" * 64, seen=None, **fields) is True
    assert items.claim("k" * 64, seen=None, **fields) is False  # a second run inserting the same item
    seen = items.get("k" * 64)
    assert seen is not None and (seen.state, seen.submissions) == ("planned", 1)
    items.upsert("k" * 64, state="submitted")
    items.upsert("k" * 64, state="submitted")  # repeated: never an IntegrityError
    seen = items.get("k" * 64)
    assert isinstance(seen, ReextractItemRow) and seen.state == "submitted"
    assert items.claim("k" * 64, seen=seen, **fields) is True  # (a stale run's item) taken once…
    assert items.claim("k" * 64, seen=seen, **fields) is False  # …not twice from the same sight
    assert timedelta(seconds=CLAIM_STALE_S) >= timedelta(minutes=1)
