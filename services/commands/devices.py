"""List the OpenCL devices the photon tracer can use, and the one it picks.

Each device is probed by building a small kernel: a platform that lists a device but cannot compile for it
(pip's PoCL 3.0-rc2 on AMD Zen-4 CPUs: ``unknown target CPU 'generic'``) is shown as skipped, with the
compiler's reason in one line, and is never chosen. ``PHASECAT_OPENCL_DEVICE`` (``P:D`` or a substring of
the description) overrides the choice.
"""

from __future__ import annotations

import argparse
import json
import os
from typing import Any


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("devices", description=__doc__, help="the OpenCL devices for photon tracing, "
                              "which work, and which one is chosen")
    p.add_argument("--json", action="store_true", help="machine-readable output on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from phasecat.pipelines.photon.opencl import DEVICE_ENV, OpenCLDeviceError, chosen_device, probe_devices

    statuses = probe_devices()
    override = os.environ.get(DEVICE_ENV, "").strip() or None
    try:
        chosen: str | None = chosen_device().selector
        problem = None
    except OpenCLDeviceError as exc:
        chosen, problem = None, str(exc)
    if args.json:
        print(json.dumps({
            "devices": [{"selector": s.selector, "description": s.description, "works": s.works,
                         "error": s.error} for s in statuses],
            "chosen": chosen, "override": override, "error": problem,
        }, indent=2))
    else:
        for s in statuses:
            mark = "*" if s.selector == chosen else " "
            state = "works" if s.works else f"skipped: {s.error}"
            print(f"{mark} {s.selector}  {s.description}  ({state})")
        if chosen is None:
            print(f"no device chosen: {problem}")
        else:
            how = f"{DEVICE_ENV}={override}" if override else "the best working device"
            print(f"chosen: {chosen} ({how})")
    return 0 if chosen is not None else 1
