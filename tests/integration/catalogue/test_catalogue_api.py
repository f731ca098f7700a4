"""The HTTP API: status codes, problem+json, auth, ETags, If-Match, pagination — both databases."""

from __future__ import annotations

import logging
from collections.abc import Iterator

import httpx
import pytest
from fastapi.testclient import TestClient

from phasecat.schemas import ExtractionResult, RigCalibration
from phasecat.services.catalogue.api import create_app
from phasecat.services.catalogue.settings import CatalogueSettings, parse_tokens
from phasecat.testing.catalogue import READ, TOKENS, WRITE, LiveServer, hg_table

PF = "/api/v1/media/milk/phase-functions"


def _client(url: str, **settings: object) -> TestClient:
    return TestClient(create_app(CatalogueSettings(database_url=url, api_tokens=TOKENS, **settings)))  # type: ignore[arg-type]


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    with _client(db_url) as c:
        yield c


def _publish_body(*tables: object, **extra: object) -> dict:
    return {"kind": "publish_request", "tables": [t.model_dump(mode="json") for t in tables], **extra}  # type: ignore[attr-defined]


def test_publish_read_and_republish_over_http(client: TestClient) -> None:
    r = client.put("/api/v1/media/milk", json={"name": "Whole milk", "tags": ["dairy"]}, headers=WRITE)
    assert r.status_code == 201, r.text
    body = _publish_body(hg_table(0.8, "R"), hg_table(0.7, "G"), hg_table(0.6, "B"), campaign="c1", rig_id="rig-a")
    r = client.post(PF, json=body, headers=WRITE)
    assert r.status_code == 201 and [i["version"] for i in r.json()["items"]] == [1, 1, 1]
    r = client.post(PF, json=body, headers=WRITE)
    assert r.status_code == 200 and not any(i["created"] for i in r.json()["items"]), "identical content creates nothing"

    one = client.get(f"{PF}/G", params={"version": "latest"})
    assert one.status_code == 200 and one.json()["version"] == 1 and one.json()["table"]["channel"] == "G"
    assert client.get(f"{PF}/G", params={"version": "1"}).json()["content_sha256"] == one.json()["content_sha256"]
    allc = client.get(PF, params={"version": "latest"}).json()
    assert [c["channel"] for c in allc["channels"]] == ["R", "G", "B"]
    assert client.get("/api/v1/media", params={"campaign": "c1"}).json()["items"][0]["slug"] == "milk"
    assert client.get("/api/v1/media", params={"rig": "rig-a"}).json()["items"][0]["rigs"] == ["rig-a"]
    assert client.get("/api/v1/media", params={"q": "%"}).json()["items"] == [], "'%' is a literal, not a wildcard"
    assert client.get("/api/v1/media", params={"q": "HOLE"}).json()["items"][0]["slug"] == "milk"
    hist = client.get(f"{PF}/R/versions").json()
    assert [v["version"] for v in hist["items"]] == [1] and hist["next_cursor"] is None


def test_extraction_result_is_accepted_as_body(client: TestClient) -> None:
    result = ExtractionResult(
        method="inverse",
        channels=[hg_table(0.8, "R")],
        medium="milk",
        campaign="c2",
        algorithm_version="1.0",
        calibration=RigCalibration(rig_id="rig-z", depth_mm=50, pixel_pitch_mm=0.1),
        result_key="b" * 64,
    )
    r = client.post(PF, json=result.model_dump(mode="json"), params={"status": "draft"}, headers=WRITE)
    assert r.status_code == 201 and r.json()["items"][0]["status"] == "draft"
    v = client.get(f"{PF}/R/versions/1").json()
    assert v["measurement"]["rig_id"] == "rig-z" and v["measurement"]["result_key"] == "b" * 64
    assert client.get(f"{PF}/R").status_code == 404, "a draft is not 'latest'"
    other = result.model_copy(update={"medium": "juice"})
    r = client.post(PF, json=other.model_dump(mode="json"), headers=WRITE)
    assert r.status_code == 400 and "juice" in r.json()["detail"]


def test_published_versions_cannot_be_changed(client: TestClient) -> None:
    client.post(PF, json=_publish_body(hg_table(0.8)), headers=WRITE)
    url = f"{PF}/R/versions/1"
    for method in ("PUT", "PATCH", "DELETE"):
        r = client.request(method, url, json={"values": [1, 2]}, headers=WRITE)
        assert r.status_code == 405, (method, r.status_code)
        assert r.headers["content-type"] == "application/problem+json" and "GET" in r.headers["allow"]
    r = client.post(f"{url}/publish", headers=WRITE)
    assert r.status_code == 409 and r.json()["status"] == 409
    r = client.post(f"{url}/retract", json={"reason": "wrong depth"}, headers=WRITE)
    assert r.status_code == 200 and r.json()["status"] == "retracted"
    assert client.post(f"{url}/retract", json={"reason": "x"}, headers=WRITE).status_code == 409
    assert client.get(url).json()["table"]["g"] == 0.8, "content unchanged after retraction"


def test_errors_are_problem_json(client: TestClient) -> None:
    r = client.get("/api/v1/media/no-such-medium")
    assert r.status_code == 404 and r.headers["content-type"] == "application/problem+json"
    p = r.json()
    assert {p["status"], p["title"]} == {404, "Not found"} and "no-such-medium" in p["detail"]
    r = client.get("/api/v1/media/Bad_Slug")
    assert r.status_code == 422 and r.headers["content-type"] == "application/problem+json"
    assert r.json()["errors"][0]["loc"] == ["path", "slug"]
    bad = _publish_body(hg_table(0.8))
    bad["tables"][0]["values"][3] = -1.0
    r = client.post(PF, json=bad, headers=WRITE)
    assert r.status_code == 422 and "negative" in r.text
    r = client.get("/api/v1/media", params={"cursor": "garbage"})
    assert r.status_code == 400 and "cursor" in r.json()["detail"]
    assert client.get(f"{PF}/Y").status_code == 422
    assert client.get(f"{PF}/R", params={"version": "../../etc"}).status_code == 422


@pytest.mark.parametrize("path", ["/api/v1/media/..%2F..%2Fetc%2Fpasswd", "/api/v1/media/%2e%2e", "/media/..%2Fsecret"])
def test_slugs_cannot_traverse_paths(client: TestClient, path: str) -> None:
    r = client.get(path)
    assert r.status_code in (404, 422), (path, r.status_code)


def test_writes_need_a_write_token_and_reads_can_be_protected(db_url: str) -> None:
    body = _publish_body(hg_table(0.8))
    with _client(db_url) as c:
        r = c.post(PF, json=body)
        assert r.status_code == 401 and r.headers["www-authenticate"].startswith("Bearer")
        assert c.post(PF, json=body, headers=READ).status_code == 403
        assert c.post(PF, json=body, headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert c.post(PF, json=body, headers={"Authorization": "Basic abc"}).status_code == 401
        assert c.post(PF, json=body, headers=WRITE).status_code == 201
        assert c.get(f"{PF}/R").status_code == 200, "reads are open by default"
    with _client(db_url, catalogue_read_requires_token=True) as c:
        assert c.get(f"{PF}/R").status_code == 401
        assert c.get("/").status_code == 401
        assert c.get(f"{PF}/R", headers=READ).status_code == 200
        assert c.get(f"{PF}/R", headers=WRITE).status_code == 200, "write implies read"
        assert c.get("/healthz").status_code == 200 and c.get("/metrics").status_code == 200
        # the API's description too: /openapi.json and /docs need a read token like every read
        for path in ("/openapi.json", "/docs"):
            r = c.get(path)
            assert r.status_code == 401 and r.headers["content-type"].startswith("application/problem+json"), path
            assert r.headers["www-authenticate"].startswith("Bearer") and "'read' scope" in r.json()["detail"]
            assert c.get(path, headers=READ).status_code == 200, path
        assert c.get("/openapi.json", headers=READ).json()["info"]["title"] == "Phasecat catalogue"
    with _client(db_url) as c:  # reads open: so is the description
        assert c.get("/openapi.json").status_code == 200 and c.get("/docs").status_code == 200


def test_token_spec_parsing_never_quotes_the_token() -> None:
    entries = parse_tokens("abc:read,write; def:read")
    assert [sorted(e.scopes) for e in entries] == [["read", "write"], ["read"]]
    with pytest.raises(ValueError) as info:
        parse_tokens("supersecret-value:admin")
    assert "supersecret-value" not in str(info.value) and "admin" in str(info.value)
    with pytest.raises(ValueError):
        CatalogueSettings(api_tokens="only-a-token")
    assert "writer-token" not in repr(CatalogueSettings(api_tokens=TOKENS))


def test_tokens_never_appear_in_logs(sqlite_url: str, caplog: pytest.LogCaptureFixture) -> None:
    """A real uvicorn server with access logging: neither valid nor invalid tokens reach a log record."""
    caplog.set_level(logging.DEBUG)
    app = create_app(CatalogueSettings(database_url=sqlite_url, api_tokens=TOKENS))
    with LiveServer(app) as srv, httpx.Client(base_url=srv.url) as http:
        assert http.post(PF, json=_publish_body(hg_table(0.8)), headers=WRITE).status_code == 201
        assert http.post(PF, json=_publish_body(hg_table(0.7)), headers={"Authorization": "Bearer leaked-guess-123"}).status_code == 401
        assert http.get(f"{PF}/R", headers=READ).status_code == 200
        assert http.get("/api/v1/media/nope", headers=WRITE).status_code == 404
    text = "\n".join(r.getMessage() + " " + repr(r.args) for r in caplog.records)
    assert "POST /api/v1/media/milk/phase-functions" in text, "the access log must have been captured"
    for secret in ("writer-token-7f3a", "reader-token-91c2", "leaked-guess-123"):
        assert secret not in text


def test_etags_and_if_none_match(client: TestClient) -> None:
    client.post(PF, json=_publish_body(hg_table(0.8)), headers=WRITE)
    for url in (f"{PF}/R", f"{PF}/R/versions", "/api/v1/media/milk", f"{PF}/R/export?format=csv", f"{PF}/R/plot.png"):
        r = client.get(url)
        assert r.status_code == 200 and r.headers["etag"].startswith('"'), url
        again = client.get(url, headers={"If-None-Match": r.headers["etag"]})
        assert again.status_code == 304 and again.content == b"", url
        assert client.get(url, headers={"If-None-Match": '"other"'}).status_code == 200
    before = client.get(f"{PF}/R").headers["etag"]
    client.post(PF, json=_publish_body(hg_table(0.7)), headers=WRITE)
    assert client.get(f"{PF}/R", headers={"If-None-Match": before}).status_code == 200, "latest moved: ETag changes"
    # Version 1 lost its 'latest' alias: its representation and ETag changed, so did its exports'.
    v1 = client.get(f"{PF}/R/versions/1")
    assert v1.json()["aliases"] == [] and v1.headers["etag"] != before
    csv_tag = client.get(f"{PF}/R/export", params={"format": "csv", "version": "1"}).headers["etag"]
    client.post(f"{PF}/R/versions/1/retract", json={"reason": "superseded"}, headers=WRITE)
    after = client.get(f"{PF}/R/versions/1", headers={"If-None-Match": v1.headers["etag"]})
    assert after.status_code == 200 and after.json()["status"] == "retracted", "a status change must change the ETag"
    assert client.get(f"{PF}/R/export", params={"format": "csv", "version": "1"}, headers={"If-None-Match": csv_tag}).status_code == 200
    json_tag = client.get(f"{PF}/R/export", params={"format": "json", "version": "1"}).headers["etag"]
    assert json_tag != after.headers["etag"], "each export format has its own ETag"


def test_alias_move_with_if_match(client: TestClient) -> None:
    client.post(PF, json=_publish_body(hg_table(0.8)), headers=WRITE)
    client.post(PF, json=_publish_body(hg_table(0.7)), headers=WRITE)
    url = f"{PF}/R/aliases/latest"
    got = client.get(url)
    etag = got.headers["etag"]
    assert got.json()["version"] == 2
    assert client.put(url, json={"version": 1}, headers=WRITE).status_code == 428
    assert client.put(url, json={"version": 1}, headers={**WRITE, "If-Match": '"alias-r999"'}).status_code == 412
    moved = client.put(url, json={"version": 1}, headers={**WRITE, "If-Match": etag})
    assert moved.status_code == 200 and moved.json()["version"] == 1 and moved.headers["etag"] != etag
    assert client.put(url, json={"version": 2}, headers={**WRITE, "If-Match": etag}).status_code == 412, "stale ETag"
    assert client.get(f"{PF}/R").json()["version"] == 1
    rec = client.put(f"{PF}/R/aliases/recommended", json={"version": 2}, headers=WRITE)
    assert rec.status_code == 201, "a new alias is created"
    assert client.get(f"{PF}/R", params={"version": "recommended"}).json()["version"] == 2
    assert client.get(f"{PF}/R/aliases/nothing").status_code == 404


def test_history_pages_with_cursor(client: TestClient) -> None:
    for i in range(5):
        client.post(PF, json=_publish_body(hg_table(0.8, seed=i)), headers=WRITE)
    seen, cursor = [], None
    while True:
        params: dict[str, str | int] = {"limit": 2} | ({"cursor": cursor} if cursor else {})
        page = client.get(f"{PF}/R/versions", params=params).json()
        seen += [v["version"] for v in page["items"]]
        cursor = page["next_cursor"]
        if not cursor:
            break
    assert seen == [5, 4, 3, 2, 1]
    d = client.get(f"{PF}/R/diff", params={"from": "1", "to": "latest"}).json()
    assert (d["from_version"], d["to_version"]) == (1, 5)


def test_history_lists_published_versions_unless_asked(client: TestClient) -> None:
    client.post(PF, json=_publish_body(hg_table(0.8, seed=1)), headers=WRITE)
    client.post(PF, json=_publish_body(hg_table(0.8, seed=2)), headers=WRITE, params={"status": "draft"})
    client.post(PF, json=_publish_body(hg_table(0.8, seed=3)), headers=WRITE)
    client.post(f"{PF}/R/versions/3/retract", json={"reason": "bad frame"}, headers=WRITE)

    def listed(**params: str) -> list[tuple[int, str]]:
        answer = client.get(f"{PF}/R/versions", params=params)
        assert answer.status_code == 200, answer.text
        return [(v["version"], v["status"]) for v in answer.json()["items"]]

    assert listed() == listed(status="published") == [(1, "published")]
    assert listed(status="draft") == [(2, "draft")] and listed(status="retracted") == [(3, "retracted")]
    assert listed(status="all", limit="1") == [(3, "retracted")]
    assert listed(status="all") == [(3, "retracted"), (2, "draft"), (1, "published")]
    bad = client.get(f"{PF}/R/versions", params={"status": "final"})
    assert bad.status_code == 422 and "final" not in bad.text


def test_service_endpoints(client: TestClient) -> None:
    assert client.get("/healthz").json()["status"] == "ok"
    client.post(PF, json=_publish_body(hg_table(0.8)), headers=WRITE)
    client.get(f"{PF}/R")
    m = client.get("/metrics").text
    assert 'phasecat_catalogue_http_requests_total{method="GET",route="/api/v1/media/{slug}/phase-functions/{channel}",status="200"} 1.0' in m
    assert "phasecat_catalogue_http_request_duration_seconds_bucket" in m
    assert 'phasecat_catalogue_versions_published_total{outcome="created"} 1.0' in m
    assert "phasecat_catalogue_versions 1.0" in m
    spec = client.get("/openapi.json").json()
    for path in (
        "/api/v1/media",
        "/api/v1/media/{slug}",
        "/api/v1/media/{slug}/phase-functions/{channel}",
        "/api/v1/media/{slug}/phase-functions/{channel}/versions",
        "/api/v1/media/{slug}/phase-functions",
        "/api/v1/media/{slug}/phase-functions/{channel}/export",
    ):
        assert path in spec["paths"], path
    assert "post" in spec["paths"]["/api/v1/media/{slug}/phase-functions"]
    assert "Problem" in spec["components"]["schemas"]
