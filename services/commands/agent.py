"""``phasecat capture-agent watch DIR …`` and ``phasecat capture-agent upload FILES …``.

The rig's calibration comes from ``--calibration FILE`` (a RigCalibration as
JSON or YAML) or from ``--depth-mm``, ``--pixel-pitch-mm`` and
``--screen-radius-mm``; the medium's coefficients, when known, from
``--sigma-t R,G,B --sigma-s R,G,B`` (mm⁻¹).
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
from pathlib import Path
from typing import Any

from ._argtypes import CHANNELS, coefficients, port
from ._exit import FAILED, INTERRUPTED

log = logging.getLogger(__name__)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", required=True, help="rig id (matches the calibration's rig_id)")
    p.add_argument("--campaign", required=True, help="campaign name the frames belong to")
    p.add_argument("--medium", required=True, help="medium slug, e.g. whole-milk-2pct")
    cal = p.add_argument_group("rig calibration (a file, or the numbers)")
    cal.add_argument("--calibration", type=Path, help="RigCalibration as JSON or YAML")
    cal.add_argument("--depth-mm", type=float, help="liquid depth L, mm")
    cal.add_argument("--pixel-pitch-mm", type=float, help="pixel size on the screen, mm")
    cal.add_argument("--screen-radius-mm", type=float, help="usable screen radius, mm")
    p.add_argument("--sigma-t", type=coefficients, help="extinction coefficients R,G,B in mm⁻¹")
    p.add_argument("--sigma-s", type=coefficients, help="scattering coefficients R,G,B in mm⁻¹")
    p.add_argument("--method", choices=["paper", "exact", "inverse"], help="estimator (default: inverse)")
    p.add_argument("--frames-per-set", type=int, help="signal frames in one bracket (else manifest or quiet period)")
    p.add_argument("--group-timeout-s", type=float, default=30.0, help="close a set after this quiet period, s")
    p.add_argument("--outbox", type=Path, help="outbox SQLite file (default: PHASECAT_DATA_DIR/agent/outbox-RIG.sqlite)")
    p.add_argument("--no-catalogue", action="store_true", help="do not publish results to the catalogue")
    p.add_argument("--no-status", action="store_true", help="do not write the job status table directly")
    p.add_argument("--metrics-port", type=port, help="serve Prometheus /metrics on 127.0.0.1:PORT")
    p.add_argument("--metrics-host", default="127.0.0.1", help="address of the Prometheus /metrics endpoint")
    p.add_argument("--retry-max-s", type=float, default=30.0, help="longest backoff after a store/broker error, s")
    p.add_argument("--timeout-s", type=float, help="with --drain: give up (exit 1) after this long, s")
    p.add_argument("--json", action="store_true", help='print the outbox depth at exit as JSON ({"outbox": {…}})')


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "capture-agent", help="watch a rig's folder, upload frames, enqueue extractions",
        description="Notice complete RAW frames, group brackets, keep a durable outbox, upload to the object "
        "store (checksum verified) and publish FrameCaptured + ExtractionRequest.",
    )
    sub = parser.add_subparsers(dest="agent_command", metavar="ACTION", required=True)
    watch = sub.add_parser("watch", help="watch DIR for new frames")
    watch.add_argument("dir", type=Path, help="directory the camera writes frames into")
    _common(watch)
    watch.add_argument("--recursive", action="store_true", help="also watch its sub-directories")
    watch.add_argument("--settle-s", type=float, default=2.0,
                       help="a whole file (its own structure: TIFF IFDs and strips, else LibRaw) unchanged this "
                       "long is complete, s")
    watch.add_argument("--incomplete-after-s", type=float, default=300.0,
                       help="a file unchanged this long but never whole is taken anyway (its set fails), s")
    watch.add_argument("--poll-s", type=float, default=1.0, help="scan period, s")
    watch.add_argument("--drain", "--once", dest="drain", action="store_true",
                       help="exit once every frame now in DIR is uploaded and published")
    watch.add_argument("--delete-after-upload", action="store_true",
                       help="delete a frame from DIR once its set is stored and published (never by default)")
    watch.set_defaults(func=run_watch)
    upload = sub.add_parser("upload", help="upload FILES (one or more frame sets) and exit")
    upload.add_argument("files", nargs="+", type=Path, help="frame files to upload (one capture or several)")
    _common(upload)
    upload.set_defaults(func=run_upload, drain=True, settle_s=0.0, incomplete_after_s=0.0, poll_s=0.2, recursive=False,
                        delete_after_upload=False)


def load_calibration(args: argparse.Namespace) -> Any:
    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas import RigCalibration

    if args.calibration is not None:
        text = args.calibration.read_text(encoding="utf-8")
        if args.calibration.suffix.lower() in {".yaml", ".yml"}:
            # lazy: PyYAML, only for YAML files
            import yaml

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
        if not isinstance(data, dict):
            raise ValueError(f"{args.calibration}: expected a RigCalibration object")
        data.setdefault("rig_id", args.rig)
        cal = RigCalibration.model_validate(data)
        if cal.rig_id != args.rig:
            raise ValueError(f"{args.calibration}: rig_id is {cal.rig_id!r} but --rig is {args.rig!r}")
        return cal
    missing = [f"--{n.replace('_', '-')}" for n in ("depth_mm", "pixel_pitch_mm") if getattr(args, n) is None]
    if missing:
        raise ValueError(f"give --calibration FILE or {' and '.join(missing)}")
    return RigCalibration(rig_id=args.rig, depth_mm=args.depth_mm, pixel_pitch_mm=args.pixel_pitch_mm,
                          screen_radius_mm=args.screen_radius_mm)


def load_coefficients(args: argparse.Namespace) -> Any:
    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas import Channel, ChannelCoefficients

    if args.sigma_t is None and args.sigma_s is None:
        return None
    if args.sigma_t is None or args.sigma_s is None:
        raise ValueError("give both --sigma-t and --sigma-s, or neither")
    return {Channel(c): ChannelCoefficients(sigma_t=t, sigma_s=s)
            for c, t, s in zip(CHANNELS, args.sigma_t, args.sigma_s, strict=True)}


def build_agent(args: argparse.Namespace, *, watch_dir: Path | None) -> Any:
    # lazy: the agent's stack (Celery, SQLAlchemy, object store: optional extras), the schemas, the settings
    from phasecat.schemas import ExtractionOptions, is_slug

    from ..agent import AgentConfig, CaptureAgent, Outbox
    from ..config import get_settings
    from ..jobs import JobStore
    from ..stores import open_store
    from ..worker.app import client_app

    if not is_slug(args.medium):
        raise ValueError(f"--medium must be a slug (lower-case letters, digits, inner hyphens), got {args.medium!r}")
    settings = get_settings()
    options = ExtractionOptions(method=args.method) if args.method else ExtractionOptions()
    cfg = AgentConfig(
        rig_id=args.rig, campaign=args.campaign, medium=args.medium, calibration=load_calibration(args),
        coefficients=load_coefficients(args), options=options, watch_dir=watch_dir, recursive=args.recursive,
        frames_per_set=args.frames_per_set, settle_s=args.settle_s, incomplete_after_s=args.incomplete_after_s,
        group_timeout_s=args.group_timeout_s,
        poll_s=args.poll_s, retry_max_s=args.retry_max_s, delete_after_publish=args.delete_after_upload,
        publish_to_catalogue=not args.no_catalogue,
    )
    outbox_path = args.outbox or settings.outbox_dir / f"outbox-{args.rig}.sqlite"
    outbox = Outbox(outbox_path)
    jobs = None
    if not args.no_status:
        try:
            jobs = JobStore(settings.database.url)
        except Exception as exc:
            log.warning("job status table unavailable (%s); the workers will record the states", exc)
    agent = CaptureAgent(cfg, outbox=outbox, store=open_store(settings), celery_app=client_app(settings),
                         jobs=jobs)
    if args.metrics_port:
        # lazy: prometheus_client, the capture-agent (optional extras, not in the core install)
        from .. import metrics
        from ..agent import outbox_collector
        from ..health import dependency_collector

        metrics.serve(args.metrics_port, host=args.metrics_host,
                      collectors=[outbox_collector(outbox_path), dependency_collector(settings)])
    return agent


def _install_stop() -> list[bool]:
    """``[stopping, interrupted]``: set by SIGTERM (a clean stop) or SIGINT (Ctrl-C)."""
    stopping = [False, False]

    def handler(sig: int, _frame: Any) -> None:
        stopping[0] = True
        stopping[1] = stopping[1] or sig == signal.SIGINT

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
    return stopping


def _run(agent: Any, args: argparse.Namespace) -> int:
    # lazy: the capture-agent (optional extras, not in the core install)
    from ..agent import AgentFatal

    stopping = _install_stop()
    try:
        rc = int(agent.run(drain=args.drain, stop=lambda: stopping[0], timeout_s=args.timeout_s))
    except AgentFatal as exc:
        print(f"phasecat capture-agent: STOPPED: {exc}", file=sys.stderr)
        return FAILED  # it ran and had to stop (a full disk, an outbox it cannot write): the work did not finish
    depth = agent.outbox.depth()
    if args.json:
        print(json.dumps({"outbox": depth}), flush=True)
    else:
        print(outbox_text(depth), flush=True)
    if stopping[1] and args.drain:
        # a run to its end (upload, watch --drain) cut short; a watch that runs until stopped stops cleanly (0)
        print("phasecat capture-agent: interrupted; the outbox keeps what is not uploaded yet", file=sys.stderr)
        return INTERRUPTED
    return rc


def outbox_text(depth: dict[str, int]) -> str:
    """The outbox at exit, for a person."""
    if not any(depth.values()):
        return "outbox empty: every frame is uploaded and every set published"
    return (f"outbox: {depth.get('frames_pending_upload', 0)} frame(s) waiting for the store, "
            f"{depth.get('sets_open', 0)} set(s) still open, {depth.get('sets_pending_publish', 0)} set(s) waiting "
            "to be published; run the agent again to send them")


def run_watch(args: argparse.Namespace) -> int:
    if not args.dir.is_dir():
        raise FileNotFoundError(f"{args.dir}: not a directory")
    agent = build_agent(args, watch_dir=args.dir)
    until = "until its outbox is empty" if args.drain else "until Ctrl-C or SIGTERM"
    print(f"phasecat capture-agent: watching {args.dir} for rig {args.rig} (campaign {args.campaign}, medium "
          f"{args.medium}) {until}; outbox {agent.outbox.path}", file=sys.stderr, flush=True)
    return _run(agent, args)


def run_upload(args: argparse.Namespace) -> int:
    # lazy: the capture-agent (optional extras, not in the core install)
    from ..agent import AgentFatal

    agent = build_agent(args, watch_dir=None)
    try:
        agent.add_files(args.files)
    except AgentFatal as exc:
        print(f"phasecat capture-agent: STOPPED: {exc}", file=sys.stderr)
        return FAILED  # it ran and had to stop (a full disk, an outbox it cannot write): the work did not finish
    return _run(agent, args)
