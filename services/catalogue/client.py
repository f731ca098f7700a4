"""A small Python client of the catalogue HTTP API (httpx).

    with CatalogueClient("http://127.0.0.1:8080", token="…") as c:
        v = c.get_phase_function("milk", "R", version="latest")
        c.export("milk", "R", "mitsuba", version=v.version)

It implements :class:`~phasecat.services.catalogue.service.CatalogueService`, as the local catalogue
does: code written against that interface runs against a server or a database alike.

Errors come back as :class:`CatalogueClientError` carrying the problem
document (``status``, ``title``, ``detail``).  The token is sent only in the
``Authorization`` header and never included in error messages.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx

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
    PublishResponse,
    VersionDiff,
)
from phasecat.schemas.lineage import ResultVersions
from phasecat.services.config import PhasecatSettings

from .errors import CatalogueClientError
from .lines import summary_line
from .service import CatalogueService

API = "/api/v1"


class CatalogueClient(CatalogueService):
    """Client of one catalogue server; ``token`` defaults to ``PHASECAT_API_TOKEN``."""

    def __init__(
        self,
        base_url: str | None = None,
        *,
        token: str | None = None,
        timeout: float = 30.0,
        http: httpx.Client | None = None,
    ) -> None:
        section = PhasecatSettings().catalogue  # built now: the environment of this call, not of the import
        base = base_url or section.url or "http://127.0.0.1:8080"
        if token is None and section.api_token is not None:
            token = section.api_token.get_secret_value()
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._own = http is None
        self.http = http or httpx.Client(base_url=base.rstrip("/"), timeout=timeout)
        self.http.headers.update(headers)

    def close(self) -> None:
        if self._own:
            self.http.close()

    def __enter__(self) -> CatalogueClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------ plumbing

    def _request(self, method: str, url: str, **kw: Any) -> httpx.Response:
        r = self.http.request(method, url, **kw)
        if r.status_code >= 400:
            try:
                problem = r.json()
            except ValueError:
                problem = {"title": r.reason_phrase, "detail": r.text[:200]}
            raise CatalogueClientError(
                r.status_code, problem if isinstance(problem, dict) else {"detail": problem}
            )
        return r

    # ------------------------------------------------------------ media

    def iter_media(
        self,
        *,
        q: str | None = None,
        tag: str | None = None,
        campaign: str | None = None,
        rig: str | None = None,
        page_size: int = 100,
    ) -> Iterator[MediumPublic]:
        """Every matching medium, following the cursor across pages."""
        params: dict[str, Any] = {
            k: v for k, v in {"q": q, "tag": tag, "campaign": campaign, "rig": rig}.items() if v
        }
        params["limit"] = page_size
        while True:
            page = self._request("GET", f"{API}/media", params=params).json()
            for item in page["items"]:
                yield MediumPublic.model_validate(item)
            if not page.get("next_cursor"):
                return
            params["cursor"] = page["next_cursor"]

    def list_media(
        self,
        *,
        q: str | None = None,
        tag: str | None = None,
        campaign: str | None = None,
        rig: str | None = None,
        page_size: int = 100,
    ) -> list[MediumPublic]:
        return list(self.iter_media(q=q, tag=tag, campaign=campaign, rig=rig, page_size=page_size))

    def get_medium(self, slug: str) -> MediumPublic:
        return MediumPublic.model_validate(self._request("GET", f"{API}/media/{slug}").json())

    def put_medium(self, slug: str, medium: MediumCreate) -> MediumPublic:
        r = self._request(
            "PUT",
            f"{API}/media/{slug}",
            content=medium.model_dump_json(),
            headers={"Content-Type": "application/json"},
        )
        return MediumPublic.model_validate(r.json())

    # ------------------------------------------------------------ phase functions

    def get_phase_function(
        self, slug: str, channel: Channel | str, *, version: str | int = "latest"
    ) -> PhaseFunctionVersionPublic:
        r = self._request(
            "GET",
            f"{API}/media/{slug}/phase-functions/{Channel(channel).value}",
            params={"version": str(version)},
        )
        return PhaseFunctionVersionPublic.model_validate(r.json())

    def get_all_channels(self, slug: str, *, version: str | int = "latest") -> MediumPhaseFunctions:
        r = self._request("GET", f"{API}/media/{slug}/phase-functions", params={"version": str(version)})
        return MediumPhaseFunctions.model_validate(r.json())

    def history(
        self, slug: str, channel: Channel | str, *, page_size: int = 100
    ) -> list[PhaseFunctionVersionSummary]:
        """All versions of a channel, newest first."""
        out: list[PhaseFunctionVersionSummary] = []
        params: dict[str, Any] = {"limit": page_size}
        while True:
            page = self._request(
                "GET", f"{API}/media/{slug}/phase-functions/{Channel(channel).value}/versions", params=params
            ).json()
            out += [PhaseFunctionVersionSummary.model_validate(v) for v in page["items"]]
            if not page.get("next_cursor"):
                return out
            params["cursor"] = page["next_cursor"]

    def diff(self, slug: str, channel: Channel | str, a: str | int, b: str | int = "latest") -> VersionDiff:
        r = self._request(
            "GET",
            f"{API}/media/{slug}/phase-functions/{Channel(channel).value}/diff",
            params={"from": str(a), "to": str(b)},
        )
        return VersionDiff.model_validate(r.json())

    def export(
        self,
        slug: str,
        channel: Channel | str,
        fmt: str,
        *,
        version: str | int = "latest",
        n: int | None = None,
    ) -> bytes:
        params: dict[str, Any] = {"format": fmt, "version": str(version)}
        if n is not None:
            params["n"] = n
        return self._request(
            "GET", f"{API}/media/{slug}/phase-functions/{Channel(channel).value}/export", params=params
        ).content

    def export_medium(self, slug: str, fmt: str, *, version: str | int = "latest", unit_mm: float = 1.0) -> bytes:
        params = {"format": fmt, "version": str(version), "unit_mm": unit_mm}
        return self._request("GET", f"{API}/media/{slug}/export", params=params).content

    def publish(
        self,
        slug: str,
        body: ExtractionResult | PublishRequest,
        *,
        status: str = "published",
        force: bool = False,
        medium_name: str | None = None,
    ) -> list[PublishedVersion]:
        """Publish; a result with an error-severity flag stays a draft unless ``force``; ``medium_name``
        creates the medium under that name first when it does not exist yet."""
        if medium_name:
            self._ensure_medium(slug, medium_name)
        params: dict[str, Any] = {"status": status}
        if force:
            params["force"] = "true"
        r = self._request(
            "POST",
            f"{API}/media/{slug}/phase-functions",
            params=params,
            content=body.model_dump_json(),
            headers={"Content-Type": "application/json"},
        )
        return PublishResponse.model_validate(r.json()).items

    def _ensure_medium(self, slug: str, name: str) -> None:
        try:
            self.get_medium(slug)
        except CatalogueClientError as exc:
            if exc.status != 404:
                raise
            self.put_medium(slug, MediumCreate(name=name))

    def publish_draft(self, slug: str, channel: Channel | str, version: int) -> PhaseFunctionVersionSummary:
        r = self._request(
            "POST", f"{API}/media/{slug}/phase-functions/{Channel(channel).value}/versions/{version}/publish"
        )
        return PhaseFunctionVersionSummary.model_validate(r.json())

    def retract(
        self, slug: str, channel: Channel | str, version: int, reason: str
    ) -> PhaseFunctionVersionSummary:
        r = self._request(
            "POST",
            f"{API}/media/{slug}/phase-functions/{Channel(channel).value}/versions/{version}/retract",
            json={"reason": reason},
        )
        return PhaseFunctionVersionSummary.model_validate(r.json())

    # ------------------------------------------------------------ aliases

    def get_alias(self, slug: str, channel: Channel | str, name: str) -> tuple[AliasPublic, str]:
        """The alias and its ETag (pass it to :meth:`move_alias`)."""
        r = self._request(
            "GET", f"{API}/media/{slug}/phase-functions/{Channel(channel).value}/aliases/{name}"
        )
        return AliasPublic.model_validate(r.json()), r.headers["ETag"]

    def move_alias(
        self, slug: str, channel: Channel | str, name: str, version: int, *, etag: str | None = None
    ) -> AliasPublic:
        headers = {"If-Match": etag} if etag else {}
        r = self._request(
            "PUT",
            f"{API}/media/{slug}/phase-functions/{Channel(channel).value}/aliases/{name}",
            json={"version": version},
            headers=headers,
        )
        return AliasPublic.model_validate(r.json())

    # ------------------------------------------------------------ lineage

    def lineage(self, slug: str, channel: Channel | str, version: str | int = "latest") -> VersionLineage:
        """Everything behind a version (an alias is resolved first: the endpoint takes a number)."""
        ch = Channel(channel).value
        number = int(version) if isinstance(version, int) or str(version).isdigit() else \
            self.get_alias(slug, ch, str(version))[0].version
        r = self._request("GET", f"{API}/media/{slug}/phase-functions/{ch}/versions/{number}/lineage")
        return VersionLineage.model_validate(r.json())

    def result_versions(self, slug: str, result_key: str) -> ResultVersions:
        r = self._request("GET", f"{API}/media/{slug}/results/{result_key}/versions")
        return ResultVersions.model_validate(r.json())

    def healthy(self) -> bool:
        try:
            return self.http.get("/healthz").status_code == 200
        except httpx.HTTPError:
            return False



__all__ = ["CatalogueClient", "CatalogueClientError", "summary_line"]
