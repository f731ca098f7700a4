"""``phasecat doctor [--repair] [--json]``: where the job tables, the object store and the catalogue disagree.

Finds stored results without a catalogue version, ``queued``/``extracting`` sets no live task holds,
``done`` sets whose result object is gone and catalogue versions whose frames are gone (see
:mod:`phasecat.services.usecases.reconcile`).  ``--repair`` publishes the orphan results, requeues the
stuck sets and re-runs the sets whose result is gone; what cannot be repaired is reported.

Exit status: 0 healthy (or everything repaired), 3 problems left, 2 bad input or a service unreachable.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

#: problems found and not (all) repaired
EXIT_PROBLEMS = 3


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("doctor", help="find (and --repair) sets, results and versions that disagree",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repair", action="store_true", help="repair what can be repaired (publish, requeue)")
    p.add_argument("--json", action="store_true", help='print {"healthy", "checked", "problems": [...]}')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # lazy: the pipeline's stack (SQLAlchemy, Celery, the catalogue), not needed for --help
    from ..config import get_settings
    from ..doctor import run_doctor

    report = run_doctor(get_settings(), repair=args.repair)
    if args.json:
        print(json.dumps(report.as_dict(), indent=1))
    else:
        c = report.checked
        checked = f"{c['sets']} set(s), {c['results']} result(s), {c['versions']} version(s) checked"
        if not report.problems:
            print(f"healthy: {checked}")
        else:
            left = len(report.unrepaired)
            print(f"{len(report.problems)} problem(s), {len(report.problems) - left} repaired, {left} left: {checked}")
            for p in report.problems:
                print(f"  {p.line()}")
            if left and not args.repair:
                print("  run `phasecat doctor --repair` to repair what can be")
    return 0 if report.healthy else EXIT_PROBLEMS
