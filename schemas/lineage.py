"""What stands behind a catalogue version (``phasecat lineage``, ``GET …/versions/{n}/lineage``).

Lineage edges are typed records (:class:`LineageEdge`): parent and child as :class:`VersionRef`, the
kind of the link and its reason.  The catalogue stores them as it always did — a version's
``parent_version`` column and its provenance's ``parents`` list of mappings
(``{channel, version, rig_id?, result_key?, role?}``) — and parses them into edges when it reads them.
A re-extraction's frame set id ``<source>~rx-<key[:12]>`` (kept in the job tables) is parsed into a
:class:`ReextractedSet` the same way.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from .common import SCHEMA_VERSION, Channel, PhasecatModel, Slug

#: How a version derives from its parent:
#: ``previous`` — the version it follows in its channel's history (``parent_version``, no named parent);
#: ``reextracted`` — the version a re-extraction of the same frames supersedes (a named parent, no role);
#: ``combined`` / ``excluded`` — a per-rig version a campaign combination used / left out (role);
#: ``derived`` — a named parent with any other role.
LineageKind = Literal["previous", "reextracted", "combined", "excluded", "derived"]
LINEAGE_KINDS: tuple[LineageKind, ...] = ("previous", "reextracted", "combined", "excluded", "derived")

#: The marker of a re-extraction's frame set id: ``<source>~rx-<content key[:12]>``
RX_MARK = "~rx-"


class VersionRef(PhasecatModel):
    """One version of one medium's channel."""

    medium: Slug
    channel: Channel
    version: int = Field(ge=1)


class LineageEdge(PhasecatModel):
    """One link of a lineage: ``child`` derives from ``parent``."""

    schema_version: str = SCHEMA_VERSION
    parent: VersionRef
    child: VersionRef
    kind: LineageKind
    reason: str | None = Field(default=None, description="why the child exists (its provenance's reason)")
    rig_id: str | None = Field(default=None, description="the parent's rig, when the link names one")


class ResultVersions(PhasecatModel):
    """The newest version per channel published from one extraction result
    (``GET /api/v1/media/{slug}/results/{result_key}/versions``)."""

    schema_version: str = SCHEMA_VERSION
    medium: Slug
    result_key: str
    versions: list[VersionRef] = Field(default_factory=list, description="one per channel, R, G, B order")


class ReextractedSet(PhasecatModel):
    """A re-extraction's frame set, parsed from its id ``<source>~rx-<key[:12]>``."""

    source: str = Field(description="the original frame set it re-extracts")
    key: str = Field(description="the first 12 hex digits of its content key")

    @property
    def frame_set_id(self) -> str:
        return f"{self.source}{RX_MARK}{self.key}"

    @classmethod
    def of(cls, source: str, content_key: str) -> ReextractedSet:
        """The re-extraction of ``source`` for the content key ``content_key``."""
        return cls(source=source, key=content_key[:12])

    @classmethod
    def parse(cls, frame_set_id: str | None) -> ReextractedSet | None:
        """The parsed id of a re-extraction's frame set; None for any other set."""
        if not frame_set_id or RX_MARK not in frame_set_id:
            return None
        source, _, key = frame_set_id.partition(RX_MARK)
        return cls(source=source, key=key)


def source_frame_set(frame_set_id: str) -> str:
    """The original frame set of ``frame_set_id``: itself unless it is a re-extraction's."""
    rx = ReextractedSet.parse(frame_set_id)
    return rx.source if rx is not None else frame_set_id


class VersionLineage(PhasecatModel):
    """A version's frames, calibration, algorithm, options, coefficients, flags, reason and parents."""

    schema_version: str = SCHEMA_VERSION
    medium: str
    medium_name: str | None = None
    channel: Channel
    version: int = Field(ge=1)
    status: str
    created_at: str | None = None
    published_at: str | None = None
    content_sha256: str
    g: float | None = None
    theta_measured_deg: list[float] | None = Field(default=None, description="measured range [min, max], degrees")
    source: str | None = Field(default=None, description="'extraction', 'combination', 'import', …")
    reason: str | None = Field(default=None, description="why this version exists")
    campaign: str | None = None
    rig_id: str | None = None
    frame_set_id: str | None = None
    source_frame_set_id: str | None = Field(
        default=None, description="the original frame set, when frame_set_id is a re-extraction's")
    result_key: str | None = None
    frames: list[dict[str, Any]] = Field(
        default_factory=list,
        description="every frame the version's numbers depend on, through any number of parents (a combination: "
                    "its combined parents' frames; excluded parents' are not): sha256, file_name (also as filename), "
                    "role (sample, dark, flat or reference), rig_id, frame_set_id (the set the frame was captured "
                    "in), version (the version that read it), object_key, campaign, captured_at, exposure_time_s")
    calibration: dict[str, Any] | None = None
    calibration_sha256: str | None = None
    algorithm_version: str | None = None
    method: str | None = None
    options: dict[str, Any] = Field(default_factory=dict, description="extraction options / parameters")
    coefficients: dict[str, Any] | None = Field(default=None, description="σt, σs used for this channel, mm⁻¹")
    conditions: dict[str, Any] | None = Field(default=None, description="measurement conditions")
    quality_flags: list[dict[str, Any]] = Field(default_factory=list)
    parent_version: int | None = None
    parents: list[dict[str, Any]] = Field(
        default_factory=list,
        description="named parents: a re-extraction's superseded version, a combination's per-rig versions "
                    "(role 'combined' or 'excluded'), each with its rig, method, reason and the frames "
                    "behind it")
    ancestry: list[dict[str, Any]] = Field(default_factory=list, description="parent_version chain, newest first")
    edges: list[LineageEdge] = Field(
        default_factory=list,
        description="the same links typed: this version's parents first (named ones, else its parent_version), "
                    "then each ancestor's link to its own parent, newest first")

    def parent_edges(self) -> list[LineageEdge]:
        """The edges into this version (its direct parents)."""
        return [e for e in self.edges if e.child.version == self.version]


__all__ = ["LINEAGE_KINDS", "RX_MARK", "LineageEdge", "LineageKind", "ReextractedSet", "ResultVersions", "VersionLineage",
           "VersionRef", "source_frame_set"]
