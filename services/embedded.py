"""Run a whole campaign through the embedded pipeline: capture-agent → queue → worker → results.

This is what ``make demo`` uses: no server, everything under one data folder (SQLite broker, result
backend and job tables, a local object store). A real worker process is started (``phasecat worker``),
the frames go through the agent's outbox and the object store exactly as in production, and the call
returns once every frame set is ``done`` or ``failed``::

    from phasecat.services.embedded import run_embedded_campaign
    run = run_embedded_campaign("frames/", rig_id="rig-1", campaign="demo", medium="milk",
                                calibration=RigCalibration(...))
    for s in run.sets:
        print(s.frame_set_id, s.state, s.result.channels if s.result else s.reason)

The same, by hand, in two shells (``--drain`` makes both exit when done)::

    PHASECAT_DATA_DIR=phasecat-data phasecat worker --queues extract,photon,render --drain
    PHASECAT_DATA_DIR=phasecat-data phasecat capture-agent watch frames/ --rig rig-1 \\
        --campaign demo --medium milk --calibration rig.json --drain
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from celery import Celery

from phasecat import schemas
from phasecat.schemas import ExtractionOptions, ExtractionResult, RigCalibration

from .agent import AgentConfig, CaptureAgent, Outbox
from .config import PhasecatSettings, environment_for
from .jobs import FrameSetStatus, JobStore, State
from .keys import render_task_id
from .stores import ObjectStore, open_store
from .waiting import wait_for_sets
from .worker.app import client_app

log = logging.getLogger(__name__)


@dataclass
class SetOutcome:
    frame_set_id: str
    state: str
    reason: str | None
    object_key: str | None
    result: ExtractionResult | None
    #: the preview the render worker made of the published versions (``render_previews=True``)
    preview: schemas.RenderResult | None = None
    preview_error: str | None = None


@dataclass
class CampaignRun:
    data_dir: Path
    sets: list[SetOutcome] = field(default_factory=list)
    wall_s: float = 0.0
    worker_log: Path | None = None

    @property
    def done(self) -> list[SetOutcome]:
        return [s for s in self.sets if s.state == State.DONE]

    @property
    def failed(self) -> list[SetOutcome]:
        return [s for s in self.sets if s.state == State.FAILED]


def embedded_settings(data_dir: str | os.PathLike[str], *, publish: str = "draft", **overrides: Any) -> PhasecatSettings:
    """The embedded mode under ``data_dir``: broker, results and store there; the database too unless
    ``PHASECAT_DATABASE_URL`` names another (the defaults themselves live in :mod:`.config`)."""
    return PhasecatSettings(data_dir=Path(data_dir).absolute(), broker_url="", result_backend="", store_url="",
                            publish=publish, **overrides)


class _Worker:
    """One ``phasecat worker`` child process with the settings' environment, logging to a file."""

    def __init__(self, settings: PhasecatSettings, *, queues: str, concurrency: int) -> None:
        self.log = settings.paths.data_dir / "logs" / "worker.log"
        self.log.parent.mkdir(parents=True, exist_ok=True)
        env = {k: v for k, v in os.environ.items() if k != "PROMETHEUS_MULTIPROC_DIR"}
        env.update(environment_for(settings))  # the child inherits everything else (PYTHONPATH included)
        argv = [sys.executable, "-m", "phasecat.services.cli", "worker", "--queues", queues,
                "--concurrency", str(concurrency), "--loglevel", "INFO"]
        with open(self.log, "ab") as fh:
            self.proc = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, env=env)

    def check(self) -> None:
        if self.proc.poll() is not None:
            raise RuntimeError(f"the worker exited with {self.proc.returncode}; see {self.log}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)


def start_worker(settings: PhasecatSettings, *, queues: str = "extract,photon,render",
                 concurrency: int = 1) -> _Worker:
    """A ``phasecat worker`` child process for these settings (``.check()`` raises once it died, ``.stop()``)."""
    settings.ensure_dirs()
    return _Worker(settings, queues=queues, concurrency=concurrency)


def _sets_of_folder(outbox: Outbox, frames_dir: str | os.PathLike[str]) -> list[str]:
    """Only the sets of this folder: the outbox may remember earlier campaigns of the same rig."""
    prefix = str(Path(frames_dir).absolute()) + os.sep
    return sorted({s.frame_set_id for s in outbox.all_sets()
                   if s.frame_set_id and any(f.path.startswith(prefix) for f in outbox.frames_of(s.set_key))})


def _outcomes(states: dict[str, FrameSetStatus], store: ObjectStore) -> list[SetOutcome]:
    out = []
    for i, st in sorted(states.items()):
        result = None
        if st.state == State.DONE and st.result_object_key:
            result = ExtractionResult.model_validate_json(store.get_bytes(st.result_object_key))
        out.append(SetOutcome(i, st.state, st.reason, st.result_object_key, result))
    return out


def run_embedded_campaign(
    frames_dir: str | os.PathLike[str],
    *,
    rig_id: str,
    campaign: str,
    medium: str,
    calibration: RigCalibration,
    coefficients: dict[schemas.Channel, schemas.ChannelCoefficients] | None = None,
    options: ExtractionOptions | None = None,
    data_dir: str | os.PathLike[str] = "phasecat-data",
    frames_per_set: int | None = None,
    concurrency: int = 1,
    publish: str = "draft",
    timeout_s: float = 1800.0,
    render_previews: bool = True,
    render_options: dict[str, Any] | None = None,
) -> CampaignRun:
    """Push every frame under ``frames_dir`` through agent, queue and a worker process; wait for all sets.

    ``render_previews``: the worker also serves the ``render`` queue and each published extraction gets a
    preview; the call then waits for the renders too and reports each in :attr:`SetOutcome.preview`.
    ``render_options`` sets the ``render`` section for this run (``width``, ``height``, ``samples``,
    ``scene``, ``max_depth``, ``density_scale``, ``time_budget_s``).
    """
    t_start = time.monotonic()
    render_previews = render_previews and publish != "off"  # only a published version gets a preview
    render = {f"render_{name}": value for name, value in (render_options or {}).items()}
    settings = embedded_settings(data_dir, publish=publish, render_previews=render_previews, **render)
    settings.ensure_dirs()
    data = settings.paths.data_dir
    queues = "extract,photon,render" if render_previews else "extract,photon"
    worker = _Worker(settings, queues=queues, concurrency=concurrency)
    try:
        cfg = AgentConfig(
            rig_id=rig_id, campaign=campaign, medium=medium, calibration=calibration, coefficients=coefficients,
            options=options or ExtractionOptions(), watch_dir=Path(frames_dir), frames_per_set=frames_per_set,
            settle_s=0.0, poll_s=0.2, retry_max_s=5.0, publish_to_catalogue=publish != "off",
        )
        outbox = Outbox(settings.outbox_dir / f"outbox-{rig_id}.sqlite")
        jobs = JobStore(settings.database.url)
        store = open_store(settings)
        app = client_app(settings)
        agent = CaptureAgent(cfg, outbox=outbox, store=store, celery_app=app, jobs=jobs)
        if agent.run(drain=True, timeout_s=timeout_s) != 0:
            raise TimeoutError(f"the capture-agent did not empty its outbox within {timeout_s:.0f} s")
        ids = _sets_of_folder(outbox, frames_dir)
        outbox.close()
        deadline = time.monotonic() + timeout_s
        states: dict[str, FrameSetStatus] = {}
        wait_for_sets(jobs, ids, timeout_s=timeout_s, check=worker.check,
                      on_finished=lambda st: states.update({st.frame_set_id: st}))
        run = CampaignRun(data_dir=data, worker_log=worker.log, sets=_outcomes(states, store))
        if render_previews:
            _wait_for_previews(run, app, worker, deadline)
        run.wall_s = time.monotonic() - t_start
        return run
    finally:
        worker.stop()


def _wait_for_previews(run: CampaignRun, celery_app: Celery, worker: _Worker, deadline: float) -> None:
    """Wait for the render task each published set queued (its id is ``render_task_id(result_key)``)."""
    for s in run.done:
        if s.result is None or s.result.result_key is None:
            continue
        pending = celery_app.AsyncResult(render_task_id(s.result.result_key))
        while not pending.ready():
            worker.check()
            if time.monotonic() > deadline:
                raise TimeoutError(f"the preview of frame set {s.frame_set_id} was not rendered in time")
            time.sleep(0.2)
        if pending.successful():
            s.preview = schemas.RenderResult.model_validate(pending.result)
        else:
            s.preview_error = str(pending.result)
            log.warning("preview of %s failed: %s", s.frame_set_id, s.preview_error)


def summarise(run: CampaignRun) -> dict[str, Any]:
    return {
        "data_dir": str(run.data_dir),
        "wall_s": round(run.wall_s, 2),
        "done": len(run.done),
        "failed": [{"frame_set_id": s.frame_set_id, "reason": s.reason} for s in run.failed],
    }
