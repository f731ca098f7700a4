"""The catalogue as a service: one interface, two implementations, so the same code runs against either.

:class:`CatalogueService` is what re-extraction, lineage, campaign reports and the ``phasecat catalogue``
commands need of the catalogue.  It is implemented by

* :class:`~phasecat.services.catalogue.local.LocalCatalogue` — the catalogue database itself (SQLite or
  PostgreSQL, through the repository), and
* :class:`~phasecat.services.catalogue.client.CatalogueClient` — a catalogue server over HTTP,

and every answer is a typed record of :mod:`phasecat.schemas` (the same one from either).  Callers outside
the catalogue use this interface, never its tables.  Errors: the local catalogue raises
:class:`~phasecat.services.catalogue.errors.CatalogueError` (``NotFound``, ``Conflict`` …), the client
:class:`~phasecat.services.catalogue.errors.CatalogueClientError` with the HTTP status.

:func:`open_catalogue` picks one: a server URL gives the client, a database URL the local catalogue.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from phasecat.schemas import Channel, ExtractionResult, VersionLineage
from phasecat.schemas.catalogue import (
    AliasPublic,
    MediumCreate,
    MediumPhaseFunctions,
    MediumPublic,
    PhaseFunctionVersionPublic,
    PhaseFunctionVersionSummary,
    PublishedVersion,
    PublishRequest,
    VersionDiff,
)
from phasecat.schemas.lineage import LineageEdge, ResultVersions


@runtime_checkable
class CatalogueService(Protocol):
    """The catalogue's operations (channels as :class:`Channel` or ``"R"``/``"G"``/``"B"``, versions as a
    number or an alias such as ``latest``)."""

    # ------------------------------------------------------------ media

    def list_media(
        self, *, q: str | None = None, tag: str | None = None, campaign: str | None = None, rig: str | None = None
    ) -> list[MediumPublic]:
        """Every matching medium, ordered by slug (all pages)."""
        ...

    def get_medium(self, slug: str) -> MediumPublic: ...

    def put_medium(self, slug: str, medium: MediumCreate) -> MediumPublic:
        """Create or replace a medium's descriptive fields."""
        ...

    # ------------------------------------------------------------ versions

    def get_phase_function(
        self, slug: str, channel: Channel | str, *, version: str | int = "latest"
    ) -> PhaseFunctionVersionPublic:
        """One version with its table and measurement."""
        ...

    def get_all_channels(self, slug: str, *, version: str | int = "latest") -> MediumPhaseFunctions: ...

    def history(
        self, slug: str, channel: Channel | str, *, status: str = "published"
    ) -> list[PhaseFunctionVersionSummary]:
        """The versions of a channel, newest first: the published ones unless ``status`` says ``draft``,
        ``retracted`` or ``all``."""
        ...

    def diff(self, slug: str, channel: Channel | str, a: str | int, b: str | int = "latest") -> VersionDiff: ...

    def export(
        self, slug: str, channel: Channel | str, fmt: str, *, version: str | int = "latest", n: int | None = None
    ) -> bytes:
        """A version as a file (``csv``, ``npz``, ``mitsuba``, …)."""
        ...

    def export_medium(self, slug: str, fmt: str, *, version: str | int = "latest", unit_mm: float = 1.0) -> bytes:
        """A whole medium for renderers (``mitsuba``, ``json``, ``csv``): per channel p(θ) and σt, σs."""
        ...

    # ------------------------------------------------------------ writes

    def publish(
        self,
        slug: str,
        body: ExtractionResult | PublishRequest,
        *,
        status: str = "published",
        force: bool = False,
        medium_name: str | None = None,
    ) -> list[PublishedVersion]:
        """Store each table as the next version of its channel (idempotent on content).  A re-extraction's
        publish is a :class:`PublishRequest` naming ``parent_version`` and, in its provenance, the parents
        and the reason; ``medium_name`` names a medium that does not exist yet."""
        ...

    def publish_draft(self, slug: str, channel: Channel | str, version: int) -> PhaseFunctionVersionSummary: ...

    def retract(self, slug: str, channel: Channel | str, version: int, reason: str) -> PhaseFunctionVersionSummary: ...

    def move_alias(
        self, slug: str, channel: Channel | str, name: str, version: int, *, etag: str | None = None
    ) -> AliasPublic:
        """Move (or create) an alias; an existing one moves only with its current ``etag``."""
        ...

    # ------------------------------------------------------------ lineage

    def lineage(self, slug: str, channel: Channel | str, version: str | int = "latest") -> VersionLineage:
        """Everything behind a version, its typed :class:`LineageEdge` records in ``edges``."""
        ...

    def parents(self, slug: str, channel: Channel | str, version: str | int = "latest") -> list[LineageEdge]:
        """The typed links into a version: its named parents (re-extracted, combined, excluded), else the
        version it follows."""
        return self.lineage(slug, channel, version).parent_edges()

    def result_versions(self, slug: str, result_key: str) -> ResultVersions:
        """The newest version per channel published from one extraction result (empty when none)."""
        ...

    def close(self) -> None: ...


def versions_by_channel(found: ResultVersions) -> dict[Channel, int]:
    """``{channel: version}`` of a :class:`ResultVersions`."""
    return {v.channel: v.version for v in found.versions}


__all__ = ["CatalogueService", "versions_by_channel"]
