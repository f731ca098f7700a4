"""A small Python client of the catalogue HTTP API (httpx).

    with CatalogueClient("http://127.0.0.1:8080", token="…") as c:
        v = c.get_phase_function("milk", "R", version="latest")
        c.export("milk", "R", "mitsuba", version=v.version)

It implements :class:`~phasecat.services.catalogue.service.CatalogueService`, as the local catalogue
does: code written against that interface runs against a server or a database alike.

Errors are typed (:mod:`.errors`, all exported here): :class:`CatalogueUnavailable` when the server
cannot be reached, times out or answers 5xx after the retries; :class:`NotFound` (404),
:class:`Unauthorized` (401), :class:`Forbidden` (403), :class:`InvalidRequest` (other 4xx, with the
problem document's detail); all are :class:`CatalogueClientError` (``status``, ``problem``, ``url``) and
:class:`CatalogueError`.  Each message is one line naming the URL and what to do.  The token is sent
only in the ``Authorization`` header and never included in error messages.

A request that got no answer is tried again (``retries`` times, with a growing pause) when repeating it
cannot do anything twice: a refused or timed-out connection (nothing was sent), or a timeout or 5xx
answer of a GET, HEAD, PUT or DELETE.  A POST that was sent is not repeated.
"""

from __future__ import annotations

import time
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

from .errors import (
    CatalogueClientError,
    CatalogueError,
    CatalogueUnavailable,
    Forbidden,
    InvalidRequest,
    NotFound,
    Unauthorized,
    answer_error,
)
from .lines import summary_line
from .service import CatalogueService

API = "/api/v1"
#: methods whose repetition changes nothing (RFC 9110 §9.2.2): retried after a timeout or a 5xx answer
IDEMPOTENT = frozenset({"GET", "HEAD", "PUT", "DELETE", "OPTIONS"})


class CatalogueClient(CatalogueService):
    """Client of one catalogue server; ``token`` defaults to ``PHASECAT_API_TOKEN``.

    ``timeout``: seconds per connect and per read; ``retries``: further tries of a request that got no
    answer or a 5xx (see the module's notes), ``retry_pause_s`` the first pause (doubling, at most 2 s).
    """

    def __init__(
        self,
        base_url: str | None = None,
        *,
        token: str | None = None,
        timeout: float | None = None,
        retries: int = 2,
        retry_pause_s: float = 0.25,
        http: httpx.Client | None = None,
    ) -> None:
        if retries < 0 or retry_pause_s < 0:
            raise ValueError(f"retries = {retries!r} and retry_pause_s = {retry_pause_s!r} must be ≥ 0")
        self.retries = retries
        self.retry_pause_s = retry_pause_s
        section = PhasecatSettings().catalogue  # built now: the environment of this call, not of the import
        base = base_url or section.url or "http://127.0.0.1:8080"
        if token is None and section.api_token is not None:
            token = section.api_token.get_secret_value()
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._own = http is None
        # connect bounded apart from read: a server that accepts and never answers fails the call after the
        # read timeout with httpx.ReadTimeout (one line in the CLI), never a hang
        read = timeout if timeout is not None else section.http_read_timeout_s
        bounds = httpx.Timeout(connect=min(section.http_connect_timeout_s, read), read=read, write=read, pool=read)
        self.http = http or httpx.Client(base_url=base.rstrip("/"), timeout=bounds)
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
        tries = self.retries + 1
        for attempt in range(1, tries + 1):
            last = attempt == tries
            try:
                r = self.http.request(method, url, **kw)
            except httpx.TransportError as exc:
                # nothing was sent when the connection failed: any method may be tried again
                unsent = isinstance(exc, httpx.ConnectError | httpx.ConnectTimeout)
                if not last and (unsent or method in IDEMPOTENT):
                    self._pause(attempt)
                    continue
                raise answer_error(None, {"detail": _reason(exc)}, method=method,
                                   url=_full_url(self.http, url, exc), tries=attempt) from exc
            if r.status_code >= 500 and not last and method in IDEMPOTENT:
                self._pause(attempt)
                continue
            if r.status_code >= 400:
                raise answer_error(r.status_code, _problem(r), method=method, url=str(r.request.url),
                                   tries=attempt if r.status_code >= 500 else 1)
            return r
        raise AssertionError("unreachable: the last try returns or raises")  # pragma: no cover

    def _pause(self, attempt: int) -> None:
        time.sleep(min(2.0, self.retry_pause_s * 2 ** (attempt - 1)))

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
        self, slug: str, channel: Channel | str, *, status: str = "published", page_size: int = 100
    ) -> list[PhaseFunctionVersionSummary]:
        """The versions of a channel, newest first: the published ones unless ``status`` says ``draft``,
        ``retracted`` or ``all``."""
        out: list[PhaseFunctionVersionSummary] = []
        params: dict[str, Any] = {"limit": page_size, "status": status}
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
        except NotFound:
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


#: ``phasecat.catalogue.Client``: the short name of the public API
Client = CatalogueClient


def _problem(r: httpx.Response) -> dict[str, Any]:
    """The answer's problem document (RFC 9457), or its reason phrase and the start of its text."""
    try:
        problem = r.json()
    except ValueError:
        return {"title": r.reason_phrase, "detail": r.text[:200]}
    return problem if isinstance(problem, dict) else {"title": r.reason_phrase, "detail": problem}


def _reason(exc: httpx.TransportError) -> str:
    """Why no answer came, in words (httpx's own text can be empty, e.g. for a read timeout)."""
    kind = {httpx.ConnectError: "cannot connect", httpx.ConnectTimeout: "connect timed out",
            httpx.ReadTimeout: "read timed out", httpx.WriteTimeout: "write timed out",
            httpx.PoolTimeout: "no free connection in time", httpx.RemoteProtocolError: "the connection broke"}
    words = next((v for k, v in kind.items() if isinstance(exc, k)), type(exc).__name__)
    text = str(exc).strip()
    return f"{words} ({text})" if text and text != words else words


def _full_url(http: httpx.Client, url: str, exc: httpx.TransportError) -> str:
    try:
        return str(exc.request.url)
    except RuntimeError:  # the request was never built
        return str(http.base_url.join(url))


__all__ = [
    "CatalogueClient",
    "CatalogueClientError",
    "CatalogueError",
    "CatalogueUnavailable",
    "Client",
    "Forbidden",
    "InvalidRequest",
    "NotFound",
    "Unauthorized",
    "summary_line",
]
