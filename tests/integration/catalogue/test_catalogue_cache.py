"""Reads of a version at the framework's speed: one lookup, 304 without a body, bodies built once —
and never a stale body when the version's status, aliases or preview change.  Both databases."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from phasecat.schemas import Channel
from phasecat.services.catalogue.api import create_app
from phasecat.services.catalogue.http.etags import BodyCache
from phasecat.services.catalogue.settings import CatalogueSettings
from phasecat.testing.catalogue import READ, TOKENS, WRITE, hg_table

PF = "/api/v1/media/milk/phase-functions"
ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    with TestClient(create_app(CatalogueSettings(database_url=db_url, api_tokens=TOKENS))) as c:
        c.app.state.catalogue.publish("milk", [hg_table(0.8, "G"), hg_table(0.7, "R")])  # type: ignore[attr-defined]
        yield c


def _cache(client: TestClient) -> BodyCache:
    cache: BodyCache = client.app.state.body_cache  # type: ignore[attr-defined]
    return cache


def test_a_version_body_is_built_once_and_revalidation_builds_nothing(client: TestClient) -> None:
    cache = _cache(client)
    first = client.get(f"{PF}/G", params={"version": "latest"})
    assert first.status_code == 200 and (cache.misses, cache.hits) == (1, 0)
    again = client.get(f"{PF}/G", params={"version": "latest"})
    assert again.content == first.content and (cache.misses, cache.hits) == (1, 1)
    by_number = client.get(f"{PF}/G/versions/1")
    assert by_number.content == first.content and by_number.headers["etag"] == first.headers["etag"]
    assert (cache.misses, cache.hits) == (1, 2), "latest and v1 share one cached body"
    not_modified = client.get(
        f"{PF}/G", params={"version": "latest"}, headers={"If-None-Match": first.headers["etag"]}
    )
    assert not_modified.status_code == 304 and not_modified.content == b""
    assert (cache.misses, cache.hits) == (1, 2), "a 304 neither builds nor reads a body"
    csv = client.get(f"{PF}/G/export", params={"format": "csv"})
    assert csv.status_code == 200 and cache.misses == 2, "another representation, another entry"


def test_status_alias_and_preview_changes_never_serve_a_stale_body(client: TestClient) -> None:
    before = client.get(f"{PF}/R/versions/1")
    assert before.json()["aliases"] == ["latest"]
    moved = client.put(f"{PF}/R/aliases/recommended", json={"version": 1}, headers=WRITE)
    assert moved.status_code == 201
    after_alias = client.get(f"{PF}/R/versions/1")
    assert after_alias.json()["aliases"] == ["latest", "recommended"]
    assert after_alias.headers["etag"] != before.headers["etag"]
    assert (
        client.get(f"{PF}/R/versions/1", headers={"If-None-Match": before.headers["etag"]}).status_code == 200
    )
    client.app.state.catalogue.set_preview("milk", Channel.R, 1, "previews/x.png")  # type: ignore[attr-defined]
    with_preview = client.get(f"{PF}/R/versions/1")
    assert with_preview.json()["preview_image_url"].endswith("/versions/1/preview.png")
    retracted = client.post(f"{PF}/R/versions/1/retract", json={"reason": "bad calibration"}, headers=WRITE)
    assert retracted.status_code == 200
    now = client.get(f"{PF}/R/versions/1")
    assert now.json()["status"] == "retracted" and now.json()["retracted_reason"] == "bad calibration"
    assert client.get(f"{PF}/R", params={"version": "latest"}).status_code == 404, "latest is gone with it"


def test_the_cache_is_bounded_in_bytes() -> None:
    cache = BodyCache(max_bytes=1000)
    for i in range(20):
        cache.get_or_build((i, "json", "t"), lambda: (b"x" * 200, "application/json"))
    assert sum(len(b) for b, _ in cache._items.values()) <= 1000 and len(cache._items) == 5
    big = cache.get_or_build((99, "json", "t"), lambda: (b"y" * 600, "application/json"))
    assert big[0] == b"y" * 600 and (99, "json", "t") not in cache._items, (
        "a body above a quarter is not kept"
    )


def _publish_elsewhere(db_url: str, g: float) -> None:
    """Publish a new G version from another process (its own engine and remembered states)."""
    code = (
        "import sys; from phasecat.services.catalogue.repository import Catalogue; "
        "from phasecat.testing.catalogue import hg_table; "
        "Catalogue.from_url(sys.argv[1]).publish('milk', [hg_table(float(sys.argv[2]), 'G')])"
    )
    subprocess.run([sys.executable, "-c", code, db_url, str(g)], check=True, cwd=ROOT, timeout=120)


def test_cached_reads_follow_a_publication_made_by_another_process(client: TestClient, db_url: str) -> None:
    cache = _cache(client)
    first = client.get(f"{PF}/G")
    assert first.json()["version"] == 1
    again = client.get(f"{PF}/G", headers={"If-None-Match": first.headers["etag"]})
    assert again.status_code == 304 and client.get(f"{PF}/G").content == first.content
    hits = cache.hits
    _publish_elsewhere(db_url, 0.6)
    moved = client.get(f"{PF}/G", params={"version": "latest"})
    assert moved.json()["version"] == 2, "latest moved in another process: never the remembered version"
    assert moved.headers["etag"] != first.headers["etag"] and cache.hits == hits
    stale = client.get(f"{PF}/G", headers={"If-None-Match": first.headers["etag"]})
    assert stale.status_code == 200 and stale.json()["version"] == 2
    old = client.get(f"{PF}/G/versions/1")
    assert old.json()["aliases"] == [], "version 1 lost latest, so its body changed too"


def test_the_fast_path_leaves_tokens_errors_and_odd_queries_to_the_routes(client: TestClient) -> None:
    assert client.get(f"{PF}/G").status_code == 200  # cached from here on
    wrong = client.get(f"{PF}/G", headers={"Authorization": "Bearer nope"})
    assert wrong.status_code == 401 and wrong.headers["content-type"] == "application/problem+json"
    assert client.get(f"{PF}/G", headers=READ).status_code == 200
    assert client.get(f"{PF}/G", params={"version": "Not an alias"}).status_code == 422
    assert client.get(f"{PF}/B").status_code == 404, "no blue channel: the route names what is missing"
    assert client.get(f"{PF}/G", params={"version": "9"}).status_code == 404
    assert client.get(f"{PF}/G", params={"version": "latest", "x": "1"}).json()["version"] == 1
    cached = client.get(f"{PF}/G")
    for name in ("x-content-type-options", "content-security-policy", "etag", "cache-control"):
        assert name in cached.headers, name
    metrics = client.get("/metrics").text
    label = 'route="/api/v1/media/{slug}/phase-functions/{channel}",status="200"'
    assert label in metrics, "answers of the fast path are counted under the route's template"


def test_reads_that_need_a_token_never_take_the_fast_path(db_url: str) -> None:
    settings = CatalogueSettings(database_url=db_url, api_tokens=TOKENS, catalogue_read_requires_token=True)
    with TestClient(create_app(settings)) as c:
        c.app.state.catalogue.publish("milk", [hg_table(0.8, "G")])  # type: ignore[attr-defined]
        assert c.get(f"{PF}/G", headers=READ).status_code == 200
        assert c.get(f"{PF}/G", headers=READ).status_code == 200  # now cached
        assert c.get(f"{PF}/G").status_code == 401
