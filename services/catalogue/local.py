"""The catalogue service answered from the catalogue database itself (SQLite or PostgreSQL).

:class:`LocalCatalogue` implements :class:`~phasecat.services.catalogue.service.CatalogueService` over the
repository (:class:`~phasecat.services.catalogue.repository.Catalogue`): the same methods and the same typed
answers as the HTTP client, without a server.
"""

from __future__ import annotations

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
    VersionStatus,
)
from phasecat.schemas.lineage import ResultVersions

from .publish import publish_body
from .repository import Catalogue
from .service import CatalogueService


class LocalCatalogue(CatalogueService):
    """The catalogue service of one database URL (migrated on first use in the process)."""

    def __init__(self, database_url: str, *, catalogue: Catalogue | None = None) -> None:
        self.cat = catalogue or Catalogue.from_url(database_url)

    @classmethod
    def of(cls, catalogue: Catalogue) -> LocalCatalogue:
        """The service of an open repository."""
        return cls("", catalogue=catalogue)

    # ------------------------------------------------------------ media

    def list_media(
        self, *, q: str | None = None, tag: str | None = None, campaign: str | None = None, rig: str | None = None
    ) -> list[MediumPublic]:
        out: list[MediumPublic] = []
        cursor = None
        while True:
            page = self.cat.list_media(q=q, tag=tag, campaign=campaign, rig=rig, cursor=cursor, limit=200)
            out += page.items
            cursor = page.next_cursor
            if cursor is None:
                return out

    def get_medium(self, slug: str) -> MediumPublic:
        return self.cat.get_medium(slug)

    def put_medium(self, slug: str, medium: MediumCreate) -> MediumPublic:
        return self.cat.upsert_medium(slug, medium)[0]

    # ------------------------------------------------------------ versions

    def get_phase_function(
        self, slug: str, channel: Channel | str, *, version: str | int = "latest"
    ) -> PhaseFunctionVersionPublic:
        return self.cat.get_version(slug, Channel(channel), version)

    def get_all_channels(self, slug: str, *, version: str | int = "latest") -> MediumPhaseFunctions:
        return self.cat.get_all_channels(slug, version)

    def history(
        self, slug: str, channel: Channel | str, *, status: str = "published"
    ) -> list[PhaseFunctionVersionSummary]:
        out: list[PhaseFunctionVersionSummary] = []
        cursor = None
        while True:
            page = self.cat.list_versions(slug, Channel(channel), cursor=cursor, limit=200, status=status)
            out += page.items
            cursor = page.next_cursor
            if cursor is None:
                return out

    def diff(self, slug: str, channel: Channel | str, a: str | int, b: str | int = "latest") -> VersionDiff:
        return self.cat.diff(slug, Channel(channel), a, b)

    def export(
        self, slug: str, channel: Channel | str, fmt: str, *, version: str | int = "latest", n: int | None = None
    ) -> bytes:
        # lazy: the file writers (NumPy, the plots' helpers)
        from . import exports

        return exports.render(self.get_phase_function(slug, channel, version=version), fmt, n=n)

    def export_medium(self, slug: str, fmt: str, *, version: str | int = "latest", unit_mm: float = 1.0) -> bytes:
        # lazy: the file writers (NumPy, the renderer tables)
        from . import exports

        return exports.render_medium(self.get_all_channels(slug, version=version), self.get_medium(slug), fmt,
                                     unit_mm=unit_mm)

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
        return publish_body(self.cat, slug, body, status=VersionStatus(status), force=force, medium_name=medium_name)

    def publish_draft(self, slug: str, channel: Channel | str, version: int) -> PhaseFunctionVersionSummary:
        return self.cat.publish_draft(slug, Channel(channel), version)

    def retract(self, slug: str, channel: Channel | str, version: int, reason: str) -> PhaseFunctionVersionSummary:
        return self.cat.retract(slug, Channel(channel), version, reason)

    def move_alias(
        self, slug: str, channel: Channel | str, name: str, version: int, *, etag: str | None = None
    ) -> AliasPublic:
        return self.cat.move_alias(slug, Channel(channel), name, version, if_match=etag)

    # ------------------------------------------------------------ lineage

    def lineage(self, slug: str, channel: Channel | str, version: str | int = "latest") -> VersionLineage:
        return self.cat.lineage(slug, Channel(channel), version)

    def result_versions(self, slug: str, result_key: str) -> ResultVersions:
        return self.cat.result_versions(slug, result_key)

    def close(self) -> None:
        pass


__all__ = ["LocalCatalogue"]
