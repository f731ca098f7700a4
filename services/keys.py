"""Every object key and idempotency key of the pipeline, and their parsing.

=====================================  ===========================================================
``frames/ab/<sha256>``                 a RAW frame, content-addressed (the SHA-256 of its bytes)
``previews/ab/<sha256>.png``           a preview image, content-addressed
``results/extraction/<key>.json``      an ``ExtractionResult``; ``key`` = ``ExtractionRequest.result_key``
``results/simulation/<key>.json``      a ``SimulationResult``; ``key`` = :func:`simulation_key`
``results/render/<key>.json``          a ``RenderResult``; ``key`` hashes tables, options and renderer
``requests/extraction/<key>.json``     the ``ExtractionRequest`` behind ``results/extraction/<key>.json``
                                       (the archive that ``phasecat reextract`` re-runs)
=====================================  ===========================================================

A result key is the SHA-256 of the canonical JSON of everything that decides the result, the
algorithm's version included, so a repeated request finds its result and a changed engine does not.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from typing import Literal

from phasecat.schemas import SimulationRequest, canonical_sha256

FRAME_PREFIX = "frames"
PREVIEW_PREFIX = "previews"
RESULT_PREFIX = "results"
REQUEST_PREFIX = "requests"

ResultKind = Literal["extraction", "simulation", "render"]
RESULT_KINDS: tuple[ResultKind, ...] = ("extraction", "simulation", "render")
KeyKind = Literal["frame", "preview", "extraction", "simulation", "render"]

_HEX64 = re.compile(r"[0-9a-f]{64}")
#: a result key: normally a SHA-256, but a request may name its own (letters, digits, ``_.-``)
_RESULT_KEY = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,127}")


def _digest(value: str, what: str) -> str:
    if not _HEX64.fullmatch(value):
        raise ValueError(f"{what} must be 64 lower-case hex digits, got {value!r}")
    return value


def frame_key(sha256: str) -> str:
    """Content-addressed key of a frame: ``frames/<first two hex>/<sha256>``."""
    _digest(sha256, "sha256")
    return f"{FRAME_PREFIX}/{sha256[:2]}/{sha256}"


def preview_key(sha256: str) -> str:
    """Content-addressed key of a preview PNG: ``previews/<first two hex>/<sha256>.png``."""
    _digest(sha256, "sha256")
    return f"{PREVIEW_PREFIX}/{sha256[:2]}/{sha256}.png"


def result_object_key(kind: ResultKind, result_key: str) -> str:
    """Where the result of ``kind`` with idempotency key ``result_key`` is stored."""
    if kind not in RESULT_KINDS:
        raise ValueError(f"result kind must be one of {', '.join(RESULT_KINDS)}, got {kind!r}")
    if not _RESULT_KEY.fullmatch(result_key):
        raise ValueError(f"result key must be letters, digits and _.- (at most 128), got {result_key!r}")
    return f"{RESULT_PREFIX}/{kind}/{result_key}.json"


def queued_request_key(frame_set_id: str) -> str:
    """Where the capture-agent keeps the ExtractionRequest of a set it queued (before any worker took it:
    a broker that loses the message leaves the set ``queued``, and ``phasecat doctor --repair`` sends it
    again from here).  The frame set id is hashed into the key (ids may hold any character)."""
    return f"{REQUEST_PREFIX}/queued/{hashlib.sha256(frame_set_id.encode('utf-8')).hexdigest()}.json"


def request_object_key(result_key: str) -> str:
    """Where the ExtractionRequest whose result key is ``result_key`` is archived."""
    if not _RESULT_KEY.fullmatch(result_key):
        raise ValueError(f"result key must be letters, digits and _.- (at most 128), got {result_key!r}")
    return f"{REQUEST_PREFIX}/extraction/{result_key}.json"


@dataclass(frozen=True)
class ParsedKey:
    """What an object key names: its kind and the digest in it."""

    kind: KeyKind
    digest: str


_PATTERNS: tuple[tuple[KeyKind, re.Pattern[str]], ...] = (
    ("frame", re.compile(rf"{FRAME_PREFIX}/([0-9a-f]{{2}})/([0-9a-f]{{64}})")),
    ("preview", re.compile(rf"{PREVIEW_PREFIX}/([0-9a-f]{{2}})/([0-9a-f]{{64}})\.png")),
    *((kind, re.compile(rf"{RESULT_PREFIX}/{kind}/()({_RESULT_KEY.pattern})\.json")) for kind in RESULT_KINDS),
)


def parse_key(key: str) -> ParsedKey:
    """The kind and digest of a pipeline object key; ``ValueError`` naming the key otherwise."""
    for kind, pattern in _PATTERNS:
        m = pattern.fullmatch(key)
        if m and (not m.group(1) or m.group(2).startswith(m.group(1))):
            return ParsedKey(kind, m.group(2))
    raise ValueError(f"{key!r} is not a pipeline object key (frames/…, previews/…, results/<kind>/….json)")


def simulation_key(req: SimulationRequest, engine_version: str) -> str:
    """Idempotency key of a simulation: the request (without its own key) and the engine's version."""
    basis = req.model_dump(mode="json", exclude={"result_key"})
    return canonical_sha256({"request": basis, "engine_version": engine_version})


def render_task_id(result_key: str) -> str:
    """Celery task id of the preview render requested after publishing extraction ``result_key``.

    Deterministic, so that whoever knows the result (the embedded runner) can wait for its preview.
    """
    return f"render-{result_key}"
