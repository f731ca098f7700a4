"""``--strict`` of the pipeline commands: which finished frame sets carry a quality flag of severity error.

Read from the results the workers stored (``results/extraction/<key>.json`` in the object store), so it
sees exactly what was published.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from typing import Any


def error_flags(settings: Any, frame_set_ids: Iterable[str]) -> dict[str, list[str]]:
    """Frame set id → its error-severity flags (``code[channel]``), for the sets done with such flags."""
    # lazy: the job tables and the store (the [pipeline] extra), only with --strict
    from ..jobs import JobStore, State
    from ..stores import open_store

    jobs = JobStore(settings.database.url)
    store = open_store(settings)
    out: dict[str, list[str]] = {}
    for fsid in frame_set_ids:
        st = jobs.get(fsid)
        if st is None or st.state != State.DONE or not st.result_object_key:
            continue
        result = store.get_json(st.result_object_key)
        codes = [f"{f.get('code')}" + (f"[{f['channel']}]" if f.get("channel") else "")
                 for f in (result.get("quality_flags") or []) if f.get("severity") == "error"]
        if codes:
            out[fsid] = codes
    return out


def report_flagged(command: str, flagged: dict[str, list[str]]) -> None:
    """One line on stderr naming the flagged sets and their flags."""
    shown = "; ".join(f"{fsid}: {', '.join(codes)}" for fsid, codes in sorted(flagged.items()))
    print(f"phasecat {command}: --strict: {len(flagged)} frame set(s) with error-severity quality flags: {shown}",
          file=sys.stderr)
