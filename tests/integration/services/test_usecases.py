"""The use-case layer (``phasecat.services.usecases``): one-way imports, and each use case run without Celery."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from phasecat.schemas import (
    Channel,
    ChannelScene,
    ExtractionOptions,
    ExtractionRequest,
    ExtractionResult,
    FrameCaptured,
    FrameRef,
    RenderRequest,
    SimulationRequest,
)
from phasecat.schemas.catalogue import PublishedVersion, VersionStatus
from phasecat.services.embedded import embedded_settings
from phasecat.services.jobs import JobStore, State
from phasecat.services.keys import frame_key, render_task_id, request_object_key, result_object_key
from phasecat.services.stores import LocalStore, sha256_file
from phasecat.services.usecases.capture import record_captured
from phasecat.services.usecases.channels import stand_in
from phasecat.services.usecases.extract import run_extraction
from phasecat.services.usecases.simulate import run_simulation
from phasecat.services.worker import simulate as simulate_task
from phasecat.testing.frames import FrameFactory

ROOT = Path(__file__).resolve().parents[3]
USECASES = ROOT / "services" / "usecases"
TASK_MODULES = [ROOT / "services" / "worker" / f"{name}.py" for name in ("extract", "render", "simulate")]


def _imports(path: Path) -> list[str]:
    """Every name ``path`` imports (``module.name`` for ``from module import name``), relative imports resolved."""
    package = "phasecat." + ".".join(path.parent.relative_to(ROOT).parts)
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package.rsplit(".", node.level - 1)[0] if node.level else ""
            name = ".".join(x for x in (base, node.module or "") if x)
            out += [f"{name}.{a.name}" for a in node.names]
    return out


def test_usecases_import_neither_celery_nor_tasks_nor_commands() -> None:
    """The arrows point one way: commands and tasks → use cases → science, stores, job tables, catalogue."""
    modules = sorted(USECASES.glob("*.py"))
    assert len(modules) >= 5, f"no use-case modules found under {USECASES}"
    bad = [(p.name, m) for p in modules for m in _imports(p)
           if m.split(".")[0] in ("celery", "kombu")
           or m.startswith(("phasecat.services.worker", "phasecat.services.commands", "phasecat.services.embedded"))]
    assert bad == []


def test_task_modules_leave_the_science_to_the_usecases() -> None:
    """A task module validates the message, calls its use case and returns the outcome: no science of its own
    (the render worker's process hook initialises Mitsuba, which is not a use case)."""
    top_level = {p.name: [m for m in _imports(p) if m.startswith("phasecat.pipelines")]
                 for p in TASK_MODULES}
    assert {name: [m for m in mods if m != "phasecat.pipelines.render._mi"] for name, mods in top_level.items()} \
        == {p.name: [] for p in TASK_MODULES}


def test_the_channel_choice_needs_no_extra(tmp_path: Path) -> None:
    """``phasecat render --extraction`` works in a render-only install: the channel choice loads no service
    framework."""
    code = ("import sys; import phasecat.services.usecases.channels; "
            "loaded = [m for m in ('prometheus_client', 'sqlalchemy', 'celery') if m in sys.modules]; "
            "assert not loaded, loaded")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]


def test_a_missing_channel_borrows_its_nearest_neighbour() -> None:
    assert stand_in(Channel.R, {Channel.R, Channel.G}) == Channel.R
    assert stand_in(Channel.R, {"G", "B"}) == Channel.G, "plain channel letters work as well"
    assert [stand_in(c, {Channel.B}) for c in Channel] == [Channel.B] * 3
    assert stand_in(Channel.G, {Channel.R, Channel.B}) == Channel.R


def test_simulation_task_returns_the_use_case_outcome(tmp_path: Path) -> None:
    req = SimulationRequest(depth_mm=10.0, photons=1000, seed=3, engine="analytic", bins=10, r_max_mm=20.0,
                            channels=[ChannelScene(channel="R", sigma_t=0.1, sigma_s=0.09, phase="hg:0.8")])
    store = LocalStore(tmp_path)
    first = run_simulation(req, store=store)
    assert first["created"] and store.exists(first["object_key"])
    assert first["object_key"] == result_object_key("simulation", first["result_key"])
    task = SimpleNamespace(store=store)
    again = simulate_task.simulate(task, req.model_dump(mode="json"))  # type: ignore[arg-type]
    assert again == {**first, "created": False}, "the task is the use case, its outcome as JSON"


def _request(store: LocalStore, frame_factory: FrameFactory, tmp_path: Path) -> ExtractionRequest:
    written = frame_factory.write_set(tmp_path / "frames", "u0", seed=5)
    refs = []
    for path in written.frames:
        sha, size = sha256_file(path)
        store.put_frame(path, sha256=sha)
        refs.append(FrameRef(sha256=sha, object_key=frame_key(sha), size_bytes=size, filename=path.name,
                             rig_id="rig-u", medium="uc-milk", campaign="uc-1"))
    return ExtractionRequest(frame_set_id="uc-set", medium="uc-milk", campaign="uc-1", frames=refs,
                             calibration=frame_factory.calibration("rig-u"), options=ExtractionOptions(method="exact"))


def test_extraction_stores_publishes_and_asks_for_its_preview(tmp_path: Path, frame_factory: FrameFactory) -> None:
    """The extraction use case with a store, job tables and a stand-in catalogue: stored result and archived
    request, one publish per run (idempotent bookkeeping), the preview asked for under its task id."""
    settings = embedded_settings(tmp_path / "data", publish="draft")
    settings.ensure_dirs()
    store = LocalStore(tmp_path / "objects")
    jobs = JobStore(settings.database.url)
    req = _request(store, frame_factory, tmp_path)
    published: list[dict[str, Any]] = []
    renders: list[tuple[RenderRequest, str]] = []

    def publisher(result: ExtractionResult, *, status: str,
                  parent_versions: dict[Channel, int] | None) -> list[PublishedVersion]:
        published.append({"set": result.frame_set_id, "status": status, "parents": parent_versions})
        return [PublishedVersion(medium="uc-milk", channel=t.channel, version=1, status=VersionStatus(status),
                                 content_sha256="0" * 64, created=len(published) == 1) for t in result.channels]

    def run() -> Any:
        return run_extraction(req, store=store, jobs=jobs, settings=settings, publisher=publisher,
                              worker="test", enqueue_render=lambda r, task_id: renders.append((r, task_id)))

    first = run()
    key = first.result_key
    assert first.created and first.object_key == result_object_key("extraction", key)
    assert store.exists(first.object_key) and store.exists(request_object_key(key))
    result = ExtractionResult.model_validate_json(store.get_bytes(first.object_key))
    assert (result.result_key, result.frame_set_id, result.medium) == (key, "uc-set", "uc-milk")
    assert result.provenance is not None and result.provenance.campaign == "uc-1"
    assert published == [{"set": "uc-set", "status": "draft", "parents": None}]
    assert first.published is not None and first.published.startswith("uc-milk draft: ")
    assert [task_id for _, task_id in renders] == [render_task_id(key)]
    assert renders[0][0].medium == "uc-milk" and set(renders[0][0].versions or {}) == {t.channel for t in result.channels}
    status = jobs.get("uc-set")
    assert status is not None and status.state == State.DONE and status.result_object_key == first.object_key

    again = run()
    assert (again.created, again.result_key, again.object_key) == (False, key, first.object_key)
    assert len(published) == 2, "a repeated request finishes the bookkeeping: the catalogue's publish again"
    assert len(renders) == 2


def test_captured_frames_enter_the_job_tables(tmp_path: Path, frame_factory: FrameFactory) -> None:
    settings = embedded_settings(tmp_path / "data")
    settings.ensure_dirs()
    jobs = JobStore(settings.database.url)
    cal = frame_factory.calibration("rig-c")
    msgs = [FrameCaptured(frame=FrameRef(sha256=f"{i:064x}", object_key=frame_key(f"{i:064x}"), size_bytes=10,
                                         filename=f"f{i}.dng", rig_id="rig-c", medium="cap-milk", campaign="cap"),
                          frame_set_id="cap-set", frames_in_set=2, calibration=cal) for i in (1, 2)]
    record_captured(jobs, msgs[:1])
    first = jobs.get("cap-set")
    assert first is not None and first.state != State.UPLOADED
    record_captured(jobs, msgs[1:])
    done = jobs.get("cap-set")
    assert done is not None and done.state == State.UPLOADED and done.rig_id == "rig-c"
