"""What a command shows on stderr while it works: tqdm bars per stage, and the live status line of a wait.

* :class:`StageBars` — one tqdm bar (with its rate and ETA) per stage of a computation that reports
  ``(stage, done, total, unit)``: ``synth-frame``'s synthesis, ``calibrate screen``'s traces.
* :class:`WaitStatus` — while ``campaign run --wait``, ``reextract --wait`` or ``requeue --wait`` follow
  their frame sets: per rig, how many are done, failed, running and waiting.  On a terminal the line is
  rewritten in place about once a second; elsewhere (a pipe, a log file) a new line is written only when
  the counts change.  :meth:`WaitStatus.close` ends with one summary line.

Both write nothing when disabled (``--no-progress``).
"""

from __future__ import annotations

import shutil
import sys
import time
from collections.abc import Sequence
from typing import Any, TextIO

#: the states of a frame set that count as running (a worker holds it); the others before done/failed wait
RUNNING = frozenset({"extracting"})
FINISHED = ("done", "failed")


class StageBars:
    """tqdm bars on stderr, one per stage; a new stage closes the bar of the one before."""

    def __init__(self, enabled: bool, *, stream: TextIO | None = None) -> None:
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.stage: str | None = None
        self.bar: Any = None
        self.opening = False  # a bar being created has drawn its first line but is not ours yet

    def __call__(self, step: Any) -> None:
        """A step object with ``stage``, ``done``, ``total`` and ``unit`` (e.g. a ``SynthStep``)."""
        self.step(step.stage, step.done, step.total, step.unit)

    def step(self, stage: str, done: int, total: int, unit: str = "it") -> None:
        if not self.enabled:
            return
        if stage != self.stage:
            self.close()
            # lazy: tqdm, only with a progress bar
            from tqdm import tqdm

            self.stage, self.opening = stage, True
            self.bar = tqdm(total=total, desc=stage, unit=unit, unit_scale=unit == "photon", file=self.stream,
                            mininterval=0.5, dynamic_ncols=True)
            self.opening = False
        if self.bar.total != total:
            self.bar.total = total
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        """Close the current bar; the next line of stderr starts on a line of its own."""
        if self.bar is not None:
            self.bar.close()
        elif self.opening:  # interrupted while the bar was being drawn: end its line
            self.stream.write("\n")
            self.stream.flush()
        self.bar, self.stage, self.opening = None, None, False


def rig_counts(sets: Sequence[Any]) -> dict[str, dict[str, int]]:
    """Per rig (``rig_id``, ``-`` when unknown): frame sets done, failed, running and waiting."""
    out: dict[str, dict[str, int]] = {}
    for s in sets:
        state = str(s.state)  # a StrEnum: its value
        c = out.setdefault(s.rig_id or "-", {"done": 0, "failed": 0, "running": 0, "waiting": 0})
        key = state if state in FINISHED else "running" if state in RUNNING else "waiting"
        c[key] += 1
    return dict(sorted(out.items()))


def _rigs_text(counts: dict[str, dict[str, int]]) -> str:
    return "; ".join(f"{rig} {c['done']} done, {c['failed']} failed, {c['running']} running, {c['waiting']} waiting"
                     for rig, c in counts.items())


class WaitStatus:
    """The live status line of a wait; called with the frame sets' current statuses at every poll."""

    def __init__(self, label: str, *, enabled: bool = True, stream: TextIO | None = None,
                 interval_s: float = 1.0) -> None:
        self.label = label
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(self.stream.isatty())
        self.interval_s = interval_s
        self.t0 = time.monotonic()
        self.last_shown = -float("inf")
        self.counts: dict[str, dict[str, int]] = {}
        self.shown_counts: dict[str, dict[str, int]] | None = None
        self.open_line = False

    def __call__(self, sets: Sequence[Any]) -> None:
        if not self.enabled:
            return
        self.counts = rig_counts(sets)
        now = time.monotonic()
        if now - self.last_shown < self.interval_s:
            return
        if not self.tty and self.counts == self.shown_counts:
            return  # a log gets a line only when something changed
        self.last_shown, self.shown_counts = now, self.counts
        line = f"{self.label}: {now - self.t0:.0f} s — {_rigs_text(self.counts)}"
        if self.tty:
            width = shutil.get_terminal_size((100, 20)).columns
            self.stream.write("\r" + line[: width - 1] + "\x1b[K")
            self.open_line = True
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def summary(self) -> str:
        """One line: the totals, the time waited and the counts per rig."""
        total = {k: sum(c[k] for c in self.counts.values()) for k in ("done", "failed", "running", "waiting")}
        n = sum(total.values())
        unfinished = total["running"] + total["waiting"]
        return (f"{self.label}: {total['done']} done, {total['failed']} failed"
                + (f", {unfinished} unfinished" if unfinished else "")
                + f" of {n} frame set(s) in {time.monotonic() - self.t0:.0f} s ({_rigs_text(self.counts)})")

    def close(self) -> None:
        """End the live line with the summary (nothing when disabled or when nothing was polled)."""
        if not self.enabled or not self.counts:
            return
        if self.open_line:
            self.stream.write("\r\x1b[K")
        self.stream.write(self.summary() + "\n")
        self.stream.flush()
        self.open_line = False
