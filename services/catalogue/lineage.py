"""Everything behind a catalogue version: ``phasecat lineage`` and ``GET …/versions/{n}/lineage``.

A version's lineage is read from the catalogue alone: the version row (status, content hash, parent
version, and the complete provenance the worker recorded: each frame's object key, capture time and
exposure, the measurement conditions, the coefficients, the reason for the version) and its measurement
row (campaign, rig, frame set, calibration and its hash, algorithm, method and options, quality flags).  Parents are followed to the first version: each with its own
reason, rig and algorithm; a combined version lists its per-rig parents (``role`` combined / excluded).

The stored links — the ``parent_version`` column and the provenance's ``parents`` mappings — are parsed
here, at the boundary, into typed :class:`~phasecat.schemas.lineage.LineageEdge` records (``edges``);
the untyped ``parents`` and ``ancestry`` lists stay as they were.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from phasecat.schemas import Channel, VersionLineage
from phasecat.schemas.lineage import LineageEdge, LineageKind, ReextractedSet, VersionRef, source_frame_set

from .models import PhaseVersionRow
from .queries import locate, medium_or_404
from .refs import parse_version_ref

#: parents followed at most (a chain of re-extractions is short; this bounds a corrupt loop)
MAX_DEPTH = 64
#: versions visited at most when collecting the frames behind one version (bounds a corrupt graph)
MAX_FRAME_VERSIONS = 4096
#: a frame's stored role → the role lineage names (the extraction's signal frames are the sample's)
FRAME_ROLES = {"signal": "sample", "sample": "sample", "dark": "dark", "flat": "flat", "reference": "reference"}


def _iso(t: Any) -> str | None:
    return t.isoformat() if t is not None else None


def _summary(row: PhaseVersionRow) -> dict[str, Any]:
    """The short description of a version used for its parents."""
    prov = dict(row.provenance or {})
    m = row.measurement
    return {
        "version": row.version,
        "status": row.status,
        "created_at": _iso(row.created_at),
        "rig_id": m.rig_id if m is not None else prov.get("rig_id"),
        "algorithm_version": (m.algorithm_version if m is not None else None) or prov.get("algorithm_version"),
        "method": (m.method if m is not None else None) or prov.get("method"),
        "reason": prov.get("reason"),
        "source": prov.get("source"),
    }


def _kind(role: Any) -> LineageKind:
    """The edge kind of a named parent's stored ``role`` (none: a re-extraction's superseded version)."""
    if role is None:
        return "reextracted"
    return role if role in ("combined", "excluded") else "derived"


def _named(row: PhaseVersionRow, channel: Channel) -> list[dict[str, Any]]:
    """The parents the version's provenance names for this channel (stored mappings, as they are)."""
    return [p for p in list((row.provenance or {}).get("parents") or [])
            if isinstance(p, dict) and p.get("channel") in (None, channel.value)]


def _number(value: Any) -> int | None:
    try:
        n = int(value)
    except (TypeError, ValueError):
        return None
    return n if n >= 1 else None


def own_frames(row: PhaseVersionRow) -> list[dict[str, Any]]:
    """The frames ``row``'s own extraction read, as its provenance (or, for older rows, its measurement's
    frame hashes) records them: each with ``file_name``, ``role``, ``rig_id``, ``frame_set_id`` and ``version``."""
    prov = dict(row.provenance or {})
    m = row.measurement
    recorded = [f for f in list(prov.get("frames") or []) if isinstance(f, dict) and f.get("sha256")]
    if not recorded:
        shas = (m.frame_sha256 if m is not None else None) or prov.get("frame_sha256") or []
        recorded = [{"sha256": sha, "role": "signal"} for sha in shas if sha]
    rig = (m.rig_id if m is not None else None) or prov.get("rig_id")
    frame_set = m.frame_set_id if m is not None else None
    out = []
    for f in recorded:
        name = f.get("file_name") or f.get("filename")
        role = str(f.get("role") or "signal")
        out.append({**f, "file_name": name, "filename": name, "role": FRAME_ROLES.get(role, role),
                    "rig_id": f.get("rig_id") or rig,
                    "frame_set_id": f.get("frame_set_id") or (source_frame_set(frame_set) if frame_set else None),
                    "version": f.get("version") or row.version})
    return out


def frames_behind(row: PhaseVersionRow, channel: Channel, by_number: dict[int, PhaseVersionRow]) -> list[dict[str, Any]]:
    """Every frame the numbers of ``row`` depend on, through any number of parents (cycle-safe, bounded).

    A version that read frames itself (an extraction, a re-extraction) depends on those; one that did not
    (a combination) depends on the frames of the named parents it was computed from — every role but
    ``excluded``, whose curve it left out.  The ``parent_version`` link alone (the previous version of the
    channel) is history, not a dependency.  Frames are listed once (by SHA-256), in the order found."""
    out: dict[str, dict[str, Any]] = {}
    seen: set[int] = set()
    stack = [row]
    while stack and len(seen) < MAX_FRAME_VERSIONS:
        current = stack.pop()
        if current.version in seen:
            continue
        seen.add(current.version)
        mine = own_frames(current)
        for f in mine:
            out.setdefault(str(f["sha256"]), f)
        if mine:
            continue
        used = [_number(p.get("version")) for p in _named(current, channel) if p.get("role") != "excluded"]
        # depth-first in the stored order: reversed, so that the first named parent is visited first
        stack += [by_number[n] for n in reversed(used) if n is not None and n in by_number and n not in seen]
    return list(out.values())


def edges_into(slug: str, channel: Channel, row: PhaseVersionRow,
               by_number: dict[int, PhaseVersionRow]) -> list[LineageEdge]:
    """The typed links into ``row``: its named parents, and its ``parent_version`` unless one of them."""
    child = VersionRef(medium=slug, channel=channel, version=row.version)
    stored = (row.provenance or {}).get("reason")
    reason = None if stored is None else str(stored)

    def edge(number: int, kind: LineageKind, rig_id: Any) -> LineageEdge:
        target = by_number.get(number)
        if rig_id is None and target is not None:
            rig_id = _summary(target)["rig_id"]
        return LineageEdge(parent=VersionRef(medium=slug, channel=channel, version=number), child=child, kind=kind,
                           reason=reason, rig_id=None if rig_id is None else str(rig_id))

    out = []
    for p in _named(row, channel):
        number = _number(p.get("version"))
        if number is not None:
            out.append(edge(number, _kind(p.get("role")), p.get("rig_id")))
    if row.parent_version is not None and row.parent_version not in {e.parent.version for e in out}:
        out.append(edge(row.parent_version, "previous", None))
    return out


def version_lineage(s: Session, slug: str, channel: Channel, ref: str | int | None = None) -> VersionLineage:
    """The lineage of (slug, channel, version or alias; latest when None)."""
    row = locate(s, slug, channel, parse_version_ref(ref))
    medium = medium_or_404(s, slug)
    m = row.measurement
    table_prov = prov = dict(row.provenance or {})
    parameters = dict((m.parameters if m is not None else None) or table_prov.get("parameters") or {})
    coefficients = (dict(parameters.get("coefficients") or {}).get(channel.value)
                    or dict(medium.coefficients or {}).get(channel.value))
    explicit = _named(row, channel)
    by_number = {
        r.version: r for r in s.scalars(select(PhaseVersionRow).where(
            PhaseVersionRow.medium_id == row.medium_id, PhaseVersionRow.channel == channel.value))
    }
    parents: list[dict[str, Any]] = []
    if explicit:  # a combination or a re-extraction names its parents
        for p in explicit:
            number = _number(p.get("version"))
            target = by_number.get(number) if number is not None else None
            entry = {**(_summary(target) if target is not None else {"version": p.get("version")}), **p,
                     "frames": frames_behind(target, channel, by_number) if target is not None else []}
            parents.append(entry)
    chain: list[dict[str, Any]] = []
    edges = edges_into(slug, channel, row, by_number)
    seen = {row.version}
    cursor = row.parent_version
    while cursor is not None and cursor not in seen and len(chain) < MAX_DEPTH:
        seen.add(cursor)
        target = by_number.get(cursor)
        if target is None:
            break
        chain.append(_summary(target))
        edges += edges_into(slug, channel, target, by_number)
        cursor = target.parent_version
    return VersionLineage.model_validate({
        "medium": slug,
        "channel": channel.value,
        "version": row.version,
        "status": row.status,
        "created_at": _iso(row.created_at),
        "published_at": _iso(row.published_at),
        "content_sha256": row.content_sha256,
        "g": row.g,
        "theta_measured_deg": None if row.theta_measured_min is None else
        [row.theta_measured_min * 57.29577951308232, (row.theta_measured_max or 0.0) * 57.29577951308232],
        "source": table_prov.get("source") or prov.get("source"),
        "reason": prov.get("reason") or table_prov.get("reason"),
        "campaign": (m.campaign if m is not None else None) or prov.get("campaign"),
        "rig_id": (m.rig_id if m is not None else None) or prov.get("rig_id"),
        "frame_set_id": m.frame_set_id if m is not None else None,
        "source_frame_set_id": rx.source if (rx := ReextractedSet.parse(m.frame_set_id if m else None)) else None,
        "result_key": m.result_key if m is not None else None,
        "frames": frames_behind(row, channel, by_number),
        "calibration": m.calibration if m is not None else None,
        "calibration_sha256": (m.calibration_sha256 if m is not None else None) or prov.get("calibration_sha256"),
        "algorithm_version": (m.algorithm_version if m is not None else None) or table_prov.get("algorithm_version"),
        "method": (m.method if m is not None else None) or table_prov.get("method"),
        "options": {k: v for k, v in parameters.items() if k != "coefficients"},
        "coefficients": coefficients,
        "conditions": prov.get("conditions") or table_prov.get("conditions"),
        "quality_flags": [q for q in ((m.quality_flags if m is not None else None) or [])
                          if q.get("channel") in (None, channel.value)],
        "parent_version": row.parent_version,
        "parents": parents,
        "ancestry": chain,
        "edges": edges,
        "medium_name": medium.name,
    })


__all__ = ["FRAME_ROLES", "edges_into", "frames_behind", "own_frames", "version_lineage"]
