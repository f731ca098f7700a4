"""The task names and broker queues: what a sender needs to address work, and nothing else.

Senders (capture-agent, ``status``, ``render --submit``, the embedded runner) use these with
``send_task``, so a sender never imports a worker's code; the task modules register their tasks
under the same names and :mod:`.app` routes each name to its queue.
"""

from __future__ import annotations

from enum import StrEnum


class Queue(StrEnum):
    """The broker queues, one per kind of work."""

    EXTRACT = "extract"
    PHOTON = "photon"
    RENDER = "render"


EXTRACT = "phasecat.extract"
FRAME_CAPTURED = "phasecat.frame_captured"
FRAMES_CAPTURED = "phasecat.frames_captured"
SIMULATE = "phasecat.simulate"
RENDER = "phasecat.render"

#: task name → queue
ROUTES: dict[str, dict[str, str]] = {
    EXTRACT: {"queue": Queue.EXTRACT},
    FRAME_CAPTURED: {"queue": Queue.EXTRACT},
    FRAMES_CAPTURED: {"queue": Queue.EXTRACT},
    SIMULATE: {"queue": Queue.PHOTON},
    RENDER: {"queue": Queue.RENDER},
}
