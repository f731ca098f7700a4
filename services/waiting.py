"""Waiting for frame sets to finish, through outages: what ``--wait`` of ``campaign run``, ``reextract`` and
``requeue`` does.

:func:`wait_for_sets` polls the job tables until every set is ``done`` or ``failed``.  A database or
broker outage (PostgreSQL restarted, Redis gone for a minute, the network cut) does not end the wait:
:class:`OutageRider` retries the poll with backoff, says once on stderr "database unreachable,
retrying…", and gives up only after ``PHASECAT_WAIT_OUTAGE_HORIZON_S`` without one good poll, with a
one-line error.  The work itself goes on meanwhile: the workers ride out the same outage with their own
retries.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

from .jobs import TERMINAL, FrameSetStatus, JobStore


def outage_errors() -> tuple[type[BaseException], ...]:
    """What a waiting client rides out: the database, the broker or the network briefly gone."""
    from kombu.exceptions import (
        OperationalError as KombuOperationalError,  # the [pipeline] extra, as SQLAlchemy
    )
    from sqlalchemy.exc import InterfaceError, OperationalError

    return (OperationalError, InterfaceError, ConnectionError, TimeoutError, KombuOperationalError)


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


class OutageRider:
    """Retries a waiting client's polls through an outage, with backoff (0.5 s doubling to 10 s) and one
    status line on stderr per outage; past ``horizon_s`` without one good poll it raises a
    ``TimeoutError`` whose one line names what stayed unreachable and the setting that bounds it."""

    def __init__(self, horizon_s: float, *, say: Callable[[str], None] = _say) -> None:
        self.horizon_s, self.say = horizon_s, say
        self.since: float | None = None
        self.delay = 0.5

    def failed(self, exc: BaseException) -> float:
        """Record one failed poll; the seconds to sleep before the next (or raise past the horizon)."""
        t = time.monotonic()
        what = "database" if "sqlalchemy" in type(exc).__module__ else "broker" \
            if "kombu" in type(exc).__module__ or "redis" in type(exc).__module__ else "database or broker"
        if self.since is None:
            self.since = t
            self.say(f"{what} unreachable, retrying… ({type(exc).__name__}: {str(exc).strip().splitlines()[0][:160] if str(exc).strip() else ''})")
        elif t - self.since > self.horizon_s:
            raise TimeoutError(f"the {what} stayed unreachable for {t - self.since:.0f} s "
                               f"(PHASECAT_WAIT_OUTAGE_HORIZON_S = {self.horizon_s:g}); the work goes on without "
                               "this command: follow it with `phasecat status`") from None
        delay, self.delay = self.delay, min(self.delay * 2, 10.0)
        return delay

    def ok(self) -> None:
        if self.since is not None:
            self.say(f"reachable again after {time.monotonic() - self.since:.0f} s; waiting on")
        self.since, self.delay = None, 0.5


#: what a wait shows: True for a tqdm bar, or a callable given every set's latest status at each poll
WaitProgress = bool | Callable[[list[FrameSetStatus]], None]


def wait_for_sets(jobs: JobStore, ids: list[str], *, timeout_s: float, progress: WaitProgress = False,
                  check: Callable[[], None] | None = None, desc: str = "extracting",
                  on_finished: Callable[[FrameSetStatus], None] | None = None,
                  outage_horizon_s: float = 300.0) -> dict[str, str]:
    """Block until every set is done or failed; returns id → state.

    ``progress``: True for a tqdm bar, or a callable that receives the latest status of every set seen so
    far at each poll (a status line).  ``check()`` runs between polls (it raises when a worker it watches died); ``on_finished(status)`` is
    called once per set as it finishes.  A database or broker outage is ridden out for
    ``outage_horizon_s`` (:class:`OutageRider`); the deadline ``timeout_s`` still stands.
    """
    bar = None
    watch = progress if callable(progress) else None
    latest: dict[str, FrameSetStatus] = {}
    if progress is True and ids:
        from tqdm import tqdm

        bar = tqdm(total=len(ids), desc=desc, unit="set")
    finished: dict[str, str] = {}
    deadline = time.monotonic() + timeout_s
    rider = OutageRider(outage_horizon_s)
    try:
        while True:
            try:
                for i in ids:
                    if i in finished:
                        continue
                    st = jobs.get(i)
                    if st is not None:
                        latest[i] = st
                    if st is not None and st.state in TERMINAL:
                        if on_finished is not None:
                            on_finished(st)
                        finished[i] = str(st.state)
                        if bar is not None:
                            bar.update(1)
                rider.ok()
                if watch is not None:
                    watch(list(latest.values()))
            except outage_errors() as exc:
                if time.monotonic() > deadline:
                    raise
                time.sleep(rider.failed(exc))
                continue
            if len(finished) == len(ids):
                return finished
            if check is not None:
                check()
            if time.monotonic() > deadline:
                waiting = [i for i in ids if i not in finished]
                raise TimeoutError(f"{len(waiting)} frame set(s) unfinished after {timeout_s:.0f} s: {waiting[:5]}")
            time.sleep(0.2)
    finally:
        if bar is not None:
            bar.close()


__all__ = ["OutageRider", "WaitProgress", "outage_errors", "wait_for_sets"]
