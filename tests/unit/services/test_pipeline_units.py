"""Pipeline building blocks without servers: settings, local store, job states, outbox, watcher, grouping."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from phasecat.services.agent.grouping import Grouper
from phasecat.services.agent.outbox import Outbox
from phasecat.services.agent.watcher import CompletenessTracker, FileState, is_candidate, list_candidates
from phasecat.services.config import PhasecatSettings
from phasecat.services.jobs import JobStore
from phasecat.services.keys import frame_key
from phasecat.services.stores import ChecksumMismatch, LocalStore, NotFound, sha256_bytes
from phasecat.services.urls import parse_s3_url, redact_url
from phasecat.services.worker.app import celery_config

STRONG = "Zq8v-Lw3n-Pp0x-Rt7y-Kd2m"


# ---------------------------------------------------------------- settings


def test_defaults_are_the_embedded_mode(tmp_path: Path) -> None:
    s = PhasecatSettings(data_dir=tmp_path / "d")
    assert s.embedded
    assert s.broker.url == f"sqla+sqlite:///{tmp_path}/d/broker.sqlite"
    assert s.broker.result_backend.startswith("db+sqlite:///") and s.store.url == f"file://{tmp_path}/d/objects"
    assert s.database.url == f"sqlite:///{tmp_path}/d/catalogue.sqlite"
    assert s.worker.publish == "draft"


def test_environment_variables_are_read(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("PHASECAT_BROKER_URL", "redis://127.0.0.1:6379/0")
    monkeypatch.setenv("PHASECAT_STORE_URL", "s3://AK:SK@127.0.0.1:9000/frames?secure=false")
    monkeypatch.setenv("PHASECAT_DATA_DIR", str(tmp_path))
    s = PhasecatSettings()
    assert not s.embedded and s.broker.url == "redis://127.0.0.1:6379/0"
    loc = parse_s3_url(s.store.url)
    assert (loc.endpoint, loc.access_key, loc.secret_key, loc.bucket, loc.secure) == ("127.0.0.1:9000", "AK", "SK", "frames", False)
    assert "SK" not in loc.redacted()


def test_s3_url_errors_name_the_missing_part() -> None:
    with pytest.raises(ValueError, match="needs a bucket"):
        parse_s3_url("s3://a:b@host:9000/")
    with pytest.raises(ValueError, match="needs credentials"):
        parse_s3_url("s3://host:9000/bucket")
    assert redact_url("redis://:hunter2@h:6379/0") == "redis://:***@h:6379/0"


@pytest.mark.parametrize(
    "field, url",
    [
        ("store_url", "s3://minioadmin:minioadmin@s3:9000/phasecat"),
        ("store_url", "s3://phasecat:short@s3:9000/phasecat"),
        ("broker_url", "redis://:redis@redis:6379/0"),
        ("database_url", "postgresql://phasecat:phasecat@db/phasecat"),
    ],
)
def test_production_refuses_weak_secrets(tmp_path: Path, field: str, url: str) -> None:
    PhasecatSettings(data_dir=tmp_path, env="development", **{field: url})  # accepted for development
    with pytest.raises(ValueError, match="refused"):
        PhasecatSettings(data_dir=tmp_path, env="production", **{field: url})


def test_production_accepts_strong_secrets(tmp_path: Path) -> None:
    s = PhasecatSettings(data_dir=tmp_path, env="production", broker_url=f"redis://:{STRONG}@redis:6379/0",
                         store_url=f"s3://phasecat-rig:{STRONG}@s3:7070/phasecat")
    assert s.env == "production"


def test_hard_time_limit_must_stay_below_visibility_timeout(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="VISIBILITY_TIMEOUT"):
        PhasecatSettings(data_dir=tmp_path, task_soft_time_limit_s=10, task_time_limit_s=4000, visibility_timeout_s=3600)
    with pytest.raises(ValueError, match="SOFT_TIME_LIMIT"):
        PhasecatSettings(data_dir=tmp_path, task_soft_time_limit_s=700, task_time_limit_s=600)


def test_celery_configuration_reliability(tmp_path: Path) -> None:
    s = PhasecatSettings(data_dir=tmp_path, broker_url="redis://127.0.0.1:1/0", result_backend="redis://127.0.0.1:1/1")
    c = celery_config(s)
    assert c["task_acks_late"] and c["task_reject_on_worker_lost"]
    assert c["accept_content"] == ["json"] and c["task_serializer"] == "json" and c["result_serializer"] == "json"
    vt = c["broker_transport_options"]["visibility_timeout"]
    assert vt == c["result_backend_transport_options"]["visibility_timeout"] == 900
    assert c["task_soft_time_limit"] < c["task_time_limit"] < vt
    # a killed worker's unacknowledged task is looked for every 10 s, not kombu's default 100 s
    bt = c["broker_transport_options"]
    assert (bt["unacked_restore_interval"], bt["unacked_restore_throttle"]) == (10, 1)
    assert bt["unacked_mutex_expire"] == 60  # not 300 s: a lock a broken connection left behind
    assert sorted(q.name for q in c["task_queues"]) == ["extract", "photon", "render"]
    assert c["task_routes"]["phasecat.simulate"] == {"queue": "photon"}
    assert c["worker_prefetch_multiplier"] == 1


# ---------------------------------------------------------------- local store


def test_local_store_is_create_only_and_verifies_checksums(tmp_path: Path) -> None:
    store = LocalStore(tmp_path / "objects")
    data = b"frame bytes" * 1000
    sha = sha256_bytes(data)
    first = store.put_bytes(frame_key(sha), data, sha256=sha)
    again = store.put_bytes(frame_key(sha), data, sha256=sha)
    assert first.created and not again.created, "a retried identical upload is a no-op"
    assert list(store.list_keys("frames/")) == [frame_key(sha)]
    with pytest.raises(ChecksumMismatch):
        store.put_bytes("frames/00/other", data, sha256="0" * 64)
    assert not store.exists("frames/00/other"), "a refused upload leaves nothing behind"
    assert store.get_verified(frame_key(sha), sha) == data
    (tmp_path / "objects" / frame_key(sha)).write_bytes(b"bit rot")
    with pytest.raises(ChecksumMismatch):
        store.get_verified(frame_key(sha), sha)
    with pytest.raises(NotFound, match="not found"):
        store.get_bytes("results/extraction/nope.json")
    with pytest.raises(ValueError, match="relative path"):
        store.put_bytes("../escape", b"x")


def test_local_store_keeps_the_first_result(tmp_path: Path) -> None:
    store = LocalStore(tmp_path)
    assert store.put_json("results/extraction/k.json", {"run": 1}).created
    assert not store.put_json("results/extraction/k.json", {"run": 2}).created
    assert store.get_json("results/extraction/k.json") == {"run": 1}


# ---------------------------------------------------------------- job states


def test_job_states_only_move_forward(tmp_path: Path) -> None:
    jobs = JobStore(f"sqlite:///{tmp_path}/jobs.sqlite")
    jobs.ensure_set("c:a:1", campaign="c", medium="m", frames_expected=2)
    jobs.ensure_set("c:a:1", campaign="c", medium="m", frames_expected=2)  # idempotent
    assert jobs.advance("c:a:1", "queued")
    assert not jobs.advance("c:a:1", "uploaded"), "a late message never moves a set backwards"
    assert jobs.advance("c:a:1", "extracting") and jobs.advance("c:a:1", "extracting"), "redelivery re-enters"
    assert jobs.fail("c:a:1", "bad_e0.dng: truncated")
    assert not jobs.advance("c:a:1", "done"), "failed is final"
    st = jobs.get("c:a:1")
    assert st is not None and st.state == "failed" and st.reason == "bad_e0.dng: truncated"
    assert st.queued_at is not None and st.started_at is not None and st.finished_at is not None
    assert jobs.counts(campaign="c") == {"failed": 1}
    with pytest.raises(ValueError, match="state must be one of"):
        jobs.advance("c:a:1", "lost")


def test_deliveries_are_counted_per_task_and_retry(tmp_path: Path) -> None:
    jobs = JobStore(f"sqlite:///{tmp_path}/jobs.sqlite")
    assert [jobs.record_delivery("t1", 0, "x") for _ in range(3)] == [1, 2, 3]
    assert jobs.record_delivery("t1", 1, "x") == 1, "a retry is a new delivery series"
    assert jobs.deliveries("t1", 0) == 3


# ---------------------------------------------------------------- outbox


def test_outbox_survives_reopening(tmp_path: Path) -> None:
    path = tmp_path / "outbox.sqlite"
    box = Outbox(path)
    kw = dict(size=10, mtime_ns=5, set_key="d/s1", role="signal", exposure_time_s=0.01, expected=2)
    assert box.add_frame(path="/r/s1_e0.dng", sha256="a" * 64, **kw)  # type: ignore[arg-type]
    assert not box.add_frame(path="/r/s1_e0.dng", sha256="a" * 64, **kw), "same file twice: one entry"  # type: ignore[arg-type]
    assert box.add_frame(path="/r/s1_e1.dng", sha256="b" * 64, **kw)  # type: ignore[arg-type]
    box.close()
    box = Outbox(path)
    assert [f.filename for f in box.due_uploads()] == ["s1_e0.dng", "s1_e1.dng"]
    box.close_set("d/s1", "c:d/s1:x")
    assert box.due_publishes() == [], "not before every frame is stored"
    for f in box.due_uploads():
        box.mark_stored(f.id, object_key=frame_key(f.sha256), bytes_sent=10)
    assert [s.set_key for s in box.due_publishes()] == ["d/s1"]
    box.mark_published("d/s1")
    assert box.idle()


def test_rewritten_identical_frame_is_recognised(tmp_path: Path) -> None:
    """A folder re-exported with the same bytes (new mtimes) is known again after one hash, not every scan."""
    box = Outbox(tmp_path / "outbox.sqlite")
    kw = dict(sha256="a" * 64, size=10, set_key="d/s1", role="signal", exposure_time_s=0.01, expected=1)
    assert box.add_frame(path="/r/s1.dng", mtime_ns=5, **kw)  # type: ignore[arg-type]
    assert not box.known("/r/s1.dng", 10, 7)
    assert not box.add_frame(path="/r/s1.dng", mtime_ns=7, **kw), "same bytes: no second entry"  # type: ignore[arg-type]
    assert box.known("/r/s1.dng", 10, 7), "the new mtime is remembered"
    assert len(box.due_uploads()) == 1


# ---------------------------------------------------------------- watcher and grouping


def test_completeness_needs_a_settled_file(tmp_path: Path) -> None:
    """The timing condition alone (the structural one has its own tests in test_pipeline_completeness.py)."""
    f = tmp_path / "a.dng"
    f.write_bytes(b"half")
    os.utime(f, ns=(1_000_000_000_000, 1_000_000_000_000))  # mtime = t 1000 s
    t = CompletenessTracker(settle_s=2.0, check=None)
    state = list_candidates(tmp_path)
    assert t.complete(state, now=1001.0) == [], "written 1 s ago: still being written"
    f.write_bytes(b"half and the rest")
    os.utime(f, ns=(1_001_500_000_000, 1_001_500_000_000))
    assert t.complete(list_candidates(tmp_path), now=1002.0) == [], "it grew"
    done = t.complete(list_candidates(tmp_path), now=1004.0)
    assert [Path(x.path).name for x in done] == ["a.dng"]
    assert t.complete([FileState(str(f), 0, 0)], now=5000.0) == [], "an empty file is never complete"


def test_temporary_names_are_ignored() -> None:
    assert is_candidate("IMG_0001.CR2") and is_candidate("set_e0.dng")
    for name in (".set_e0.dng", "set_e0.dng.part", "set_e0.dng.tmp", "notes.txt", "set.json"):
        assert not is_candidate(name), name


def test_grouping_by_manifest_and_by_name(tmp_path: Path) -> None:
    (tmp_path / "m1.json").write_text(json.dumps({"frames": [{"file": "m1_e0.dng", "exposure_time_s": 0.01},
                                                             {"file": "m1_e1.dng", "exposure_time_s": 0.04}],
                                                  "darks": [{"file": "m1_dark_e0.dng", "exposure_time_s": 0.01}]}))
    g = Grouper()
    p = g.place(tmp_path / "m1_e1.dng")
    assert (p.set_key, p.role, p.exposure_time_s, p.expected) == (f"{tmp_path.name}/m1", "signal", 0.04, 3)
    assert g.place(tmp_path / "m1_dark_e0.dng").role == "dark"
    q = g.place(tmp_path / "milk_e2.nef")
    assert (q.set_key, q.role, q.expected) == (f"{tmp_path.name}/milk", "signal", None)
    assert g.place(tmp_path / "milk_flat.nef").role == "flat"
    assert g.place(tmp_path / "IMG_0042.CR2").set_key == f"{tmp_path.name}/IMG_0042"


# ---------------------------------------------------------------- agent, in process, embedded broker


def test_agent_uploads_and_publishes_into_the_embedded_broker(tmp_path: Path) -> None:
    from phasecat.schemas import RigCalibration
    from phasecat.services.agent import AgentConfig, AgentFatal, CaptureAgent
    from phasecat.services.worker.app import client_app, queue_lengths

    s = PhasecatSettings(data_dir=tmp_path / "data")
    incoming = tmp_path / "in"
    incoming.mkdir()
    for name in ("s1_e0.dng", "s1_e1.dng", "s2_e0.dng"):
        (incoming / name).write_bytes(name.encode() * 100)
        os.utime(incoming / name, ns=(1_000_000_000_000, 1_000_000_000_000))
    cfg = AgentConfig(rig_id="r", campaign="c", medium="m", watch_dir=incoming, settle_s=1.0, group_timeout_s=5.0,
                      check_structure=False,  # placeholder bytes, not RAW files
                      frames_per_set=None, calibration=RigCalibration(rig_id="r", depth_mm=20, pixel_pitch_mm=0.1))
    store = LocalStore(tmp_path / "objects")
    clock = [2000.0]
    agent = CaptureAgent(cfg, outbox=Outbox(tmp_path / "outbox.sqlite"), store=store, celery_app=client_app(s),
                         jobs=JobStore(s.database.url), clock=lambda: clock[0])
    assert agent.step() == {"added": 3, "closed": 0, "stored": 3, "published": 0}
    clock[0] += 10.0  # the quiet period closes both sets
    assert agent.step()["published"] == 2
    assert queue_lengths(client_app(s), ("extract",))["extract"] == 2 * 2, "per set: its FrameCaptured + its request"
    assert len(list(store.list_keys("frames/"))) == 3
    assert sorted(x.state for x in JobStore(s.database.url).list_sets(campaign="c")) == ["queued", "queued"]
    assert sorted(p.name for p in incoming.iterdir()) == ["s1_e0.dng", "s1_e1.dng", "s2_e0.dng"], "nothing deleted"
    (incoming / "broken.dng").mkdir()  # not a readable file
    with pytest.raises(AgentFatal, match="broken.dng"):
        agent.add_file(incoming / "broken.dng")


def test_capture_agent_calibration_from_yaml_or_numbers(tmp_path: Path) -> None:
    import argparse

    from phasecat.services.commands.agent import load_calibration, load_coefficients

    (tmp_path / "rig.yaml").write_text("rig_id: rig-7\ndepth_mm: 25.5\npixel_pitch_mm: 0.08\nscreen_radius_mm: 60\n")
    ns = argparse.Namespace(calibration=tmp_path / "rig.yaml", rig="rig-7", depth_mm=None, pixel_pitch_mm=None,
                            screen_radius_mm=None, sigma_t=[0.1, 0.2, 0.3], sigma_s=[0.09, 0.18, 0.27])
    cal = load_calibration(ns)
    assert (cal.rig_id, cal.depth_mm, cal.pixel_pitch_mm, cal.screen_radius_mm) == ("rig-7", 25.5, 0.08, 60.0)
    coef = load_coefficients(ns)
    assert coef is not None and coef["G"].sigma_t == 0.2 and coef["B"].sigma_s == 0.27
    ns.rig = "rig-8"
    with pytest.raises(ValueError, match="rig_id is 'rig-7' but --rig is 'rig-8'"):
        load_calibration(ns)
    ns.calibration = None
    with pytest.raises(ValueError, match="--depth-mm and --pixel-pitch-mm"):
        load_calibration(ns)
    ns.depth_mm, ns.pixel_pitch_mm = 30.0, 0.1
    assert load_calibration(ns).depth_mm == 30.0
    ns.sigma_s = None
    with pytest.raises(ValueError, match="both --sigma-t and --sigma-s"):
        load_coefficients(ns)


def test_an_incomplete_set_times_out_and_fails_with_a_reason(tmp_path: Path) -> None:
    """``--frames-per-set 3`` with two frames: after ``--group-timeout-s`` the set fails, naming why."""
    from phasecat.schemas import RigCalibration
    from phasecat.services.agent import AgentConfig, CaptureAgent
    from phasecat.services.worker.app import client_app, queue_lengths

    s = PhasecatSettings(data_dir=tmp_path / "data")
    incoming = tmp_path / "in"
    incoming.mkdir()
    for name in ("s1_e0.dng", "s1_e1.dng"):
        (incoming / name).write_bytes(name.encode() * 100)
        os.utime(incoming / name, ns=(1_000_000_000_000, 1_000_000_000_000))
    cfg = AgentConfig(rig_id="r", campaign="c", medium="m", watch_dir=incoming, settle_s=1.0, group_timeout_s=5.0,
                      check_structure=False,  # placeholder bytes, not RAW files
                      frames_per_set=3, calibration=RigCalibration(rig_id="r", depth_mm=20, pixel_pitch_mm=0.1))
    clock = [2000.0]
    box = Outbox(tmp_path / "outbox.sqlite")
    jobs = JobStore(s.database.url)
    agent = CaptureAgent(cfg, outbox=box, store=LocalStore(tmp_path / "objects"), celery_app=client_app(s),
                         jobs=jobs, clock=lambda: clock[0])
    assert agent.step()["closed"] == 0
    clock[0] += 4.0
    assert agent.step()["closed"] == 0, "still within the group timeout"
    clock[0] += 2.0
    assert agent.step() == {"added": 0, "closed": 1, "stored": 0, "published": 0}
    (failed,) = jobs.list_sets(campaign="c")
    assert failed.state == "failed" and failed.reason is not None
    assert "incomplete: 2 of 3 frames" in failed.reason and "--group-timeout-s" in failed.reason
    assert box.idle(), "nothing left to publish: the outbox drains"
    assert queue_lengths(client_app(s), ("extract",))["extract"] == 0, "an incomplete set is never extracted"
