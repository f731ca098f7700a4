"""The worker's doctor timer: ``doctor --repair`` every ``PHASECAT_DOCTOR_INTERVAL_S`` seconds, in process.

A set left in ``extracting`` (its archived request in the store, nothing moving it) is requeued by the
timer through the embedded broker — the message is there for the next worker — and a set that never
started stays as it is (reported, never failed: it may be waiting behind a long queue).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text

from phasecat import schemas as s
from phasecat.services.doctor import DoctorTimer, run_doctor
from phasecat.services.embedded import embedded_settings
from phasecat.services.jobs import JobStore, State
from phasecat.services.keys import request_object_key
from phasecat.services.stores import open_store
from phasecat.testing.servers import wait_for

pytestmark = pytest.mark.integration


def test_the_timer_requeues_a_stuck_set_and_leaves_one_that_never_started(tmp_path: Path) -> None:
    settings = embedded_settings(tmp_path / "data", doctor_stale_s=0.5)
    store, jobs = open_store(settings), JobStore(settings.database.url)
    cal = s.RigCalibration(rig_id="r", depth_mm=50, pixel_pitch_mm=0.1)
    frame = s.FrameRef(sha256="ab" * 32, object_key="frames/ab/" + "ab" * 32, size_bytes=10, rig_id="r",
                       medium="milk", campaign="c")
    request = s.ExtractionRequest(frame_set_id="held", medium="milk", campaign="c", frames=[frame], calibration=cal)
    key = request.result_key("extract-0.0.1")
    store.put_json(request_object_key(key), request.model_dump(mode="json"))
    for fsid in ("held", "waiting"):
        jobs.ensure_set(fsid, campaign="c", medium="milk", rig_id="r", frames_expected=1)
        jobs.advance(fsid, State.QUEUED)
    jobs.begin_extraction("held", campaign="c", medium="milk", rig_id="r", frames_expected=1, result_key=key)

    wait_for(lambda: not run_doctor(settings).healthy, timeout=30, what="the sets older than the stale bound")
    timer = DoctorTimer(settings, 0.2).start()
    try:
        wait_for(lambda: jobs.get("held").state == State.QUEUED, timeout=60,  # type: ignore[union-attr]
                 what="the stuck set requeued by the timer")
    finally:
        timer.stop()
    assert timer.rounds >= 1
    assert jobs.get("waiting").state == State.QUEUED  # type: ignore[union-attr]
    broker = settings.broker.url.removeprefix("sqla+")
    engine = create_engine(broker)
    with engine.connect() as conn:
        headers = [json.loads(p)["headers"] for (p,) in conn.execute(text("SELECT payload FROM kombu_message"))]
    engine.dispose()
    assert any(h["task"] == "phasecat.extract" and "'held'" in h["argsrepr"] for h in headers), headers
    waiting = [p for p in run_doctor(settings).problems if p.subject == "waiting"]
    assert [(p.kind, p.repair) for p in waiting] == [("stuck_set", None)], waiting
