"""The catalogue under hostile or careless input, on both databases where the database is involved.

Each test reproduces one defect a red-team pass found: error-flagged results moving ``latest``,
self-inconsistent tables, NUL bytes and forged cursors answered with 500, bodies read before
authentication and without a limit, a token quoted in a settings error, missing security headers,
``server: uvicorn``, Swagger UI from a CDN, an If-Match list refused, a new alias answered 200.
"""

from __future__ import annotations

import base64
import json
import math
import os
import re
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from phasecat.schemas import PhaseFunctionTable
from phasecat.services.catalogue.api import create_app
from phasecat.services.catalogue.environment import SettingsError, load_settings
from phasecat.services.catalogue.repository import Catalogue
from phasecat.services.catalogue.settings import CatalogueSettings
from phasecat.services.catalogue.tables import MAX_TABLE_POINTS
from phasecat.testing.catalogue import TOKENS, WRITE, LiveServer, free_port, hg_table

PF = "/api/v1/media/milk/phase-functions"
ERROR_FLAG = {"code": "low_snr", "channel": "R", "severity": "error", "message": "signal below the noise"}


def _body(*tables: PhaseFunctionTable, **extra: object) -> dict:
    return {"kind": "publish_request", "tables": [t.model_dump(mode="json") for t in tables], **extra}


def _cursor(payload: object) -> str:
    return base64.urlsafe_b64encode(json.dumps(payload).encode()).decode().rstrip("=")


def _is_problem(r: httpx.Response, *codes: int) -> None:
    assert r.status_code in codes, f"{r.request.method} {r.request.url} → {r.status_code}: {r.text[:300]}"
    assert r.headers["content-type"].startswith("application/problem+json"), r.headers["content-type"]
    assert r.json()["status"] == r.status_code


@pytest.fixture
def client(db_url: str) -> Iterator[TestClient]:
    app = create_app(
        CatalogueSettings(database_url=db_url, api_tokens=TOKENS), max_body_bytes=4 * 1024 * 1024
    )
    with TestClient(app) as c:
        yield c


# ---------------------------------------------------------------- results and tables


def test_error_flagged_results_are_stored_but_do_not_become_latest(client: TestClient) -> None:
    assert client.post(PF, json=_body(hg_table(0.8)), headers=WRITE).status_code == 201
    flagged = _body(hg_table(0.3, seed=1), quality_flags=[ERROR_FLAG])
    r = client.post(PF, json=flagged, headers=WRITE)
    assert r.status_code == 201 and r.json()["items"][0] == {
        **r.json()["items"][0],
        "version": 2,
        "status": "draft",
    }
    stored = client.get(f"{PF}/R/versions/2")
    assert stored.status_code == 200, "stored and visible"
    assert stored.json()["measurement"]["quality_flags"][0]["severity"] == "error"
    assert client.get(f"{PF}/R").json()["version"] == 1, "latest did not move"
    forced = client.post(PF, params={"force": "true"}, json=flagged, headers=WRITE)
    assert forced.status_code == 200 and forced.json()["items"][0]["status"] == "published"
    assert client.get(f"{PF}/R").json()["version"] == 2, "forced: latest follows"


def test_error_flagged_extraction_result_stays_a_draft_in_the_repository(db_url: str) -> None:
    from phasecat.services.catalogue.repository import MeasurementInput

    cat = Catalogue.from_url(db_url)
    (v,) = cat.publish("milk", [hg_table(0.8)], measurement=MeasurementInput(quality_flags=[ERROR_FLAG]))
    assert v.status == "draft" and cat.list_versions("milk", hg_table(0.8).channel).items[0].aliases == []


def _hg(g: float, theta: np.ndarray) -> np.ndarray:
    return (1 - g * g) / (4 * math.pi * (1 + g * g - 2 * g * np.cos(theta)) ** 1.5)


def test_self_inconsistent_tables_are_refused(client: TestClient) -> None:
    theta = np.linspace(0.0, math.pi, 721)
    lying = PhaseFunctionTable(channel="R", theta=theta.tolist(), values=_hg(0.5, theta).tolist(), g=-0.99)
    r = client.post(PF, json=_body(lying), headers=WRITE)
    _is_problem(r, 422)
    assert "mean cosine" in r.json()["detail"] and "channel R" in r.json()["detail"]
    part = np.linspace(0.1, 0.5, 50)
    huge = PhaseFunctionTable(channel="G", theta=part.tolist(), values=[1e30] * 50, g=0.9)
    _is_problem(client.post(PF, json=_body(huge), headers=WRITE), 422)
    too_much = PhaseFunctionTable(channel="B", theta=part.tolist(), values=[50.0] * 50, g=0.9)  # ∫ ≈ 11.7 > 1
    r = client.post(PF, json=_body(too_much), headers=WRITE)
    _is_problem(r, 422)
    assert "more than the whole sphere" in r.json()["detail"]
    honest = PhaseFunctionTable(channel="B", theta=part.tolist(), values=_hg(0.9, part).tolist(), g=0.9)
    assert client.post(PF, json=_body(honest), headers=WRITE).status_code == 201
    assert client.get("/api/v1/media/milk").json()["channels"][0]["channel"] == "B", (
        "nothing of the refused stored"
    )


# ---------------------------------------------------------------- NUL bytes, forged cursors


def test_nul_bytes_and_forged_cursors_answer_4xx(client: TestClient) -> None:
    assert client.post(PF, json=_body(hg_table(0.8)), headers=WRITE).status_code == 201
    for name in ("q", "tag", "campaign", "rig"):
        _is_problem(client.get("/api/v1/media", params={name: "a\x00b"}), 400, 422)
    assert client.get("/", params={"q": "a\x00b"}).status_code in (400, 422)
    _is_problem(client.put("/api/v1/media/milk", json={"name": "a\x00b"}, headers=WRITE), 400, 422)
    _is_problem(
        client.put("/api/v1/media/milk", json={"name": "ok", "description": "x\x00"}, headers=WRITE), 400, 422
    )
    _is_problem(client.post(PF, json=_body(hg_table(0.7, seed=3), campaign="c\x00"), headers=WRITE), 400, 422)
    _is_problem(client.post(PF, json=_body(hg_table(0.7, seed=3), rig_id="r\x00"), headers=WRITE), 400, 422)
    _is_problem(
        client.post(f"{PF}/R/versions/1/retract", json={"reason": "bad\x00"}, headers=WRITE), 400, 422
    )
    assert client.get(f"{PF}/R").json()["status"] == "published", "the refused retraction changed nothing"
    for cursor in (
        _cursor({"after": "\ud800"}),
        _cursor({"after": "a\x00"}),
        _cursor({"after": ["x"]}),
        "!!",
    ):
        _is_problem(client.get("/api/v1/media", params={"cursor": cursor}), 400, 422)
    for cursor in (
        _cursor({"before": 99999999999999999999999}),
        _cursor({"before": -1}),
        _cursor({"before": 1.5}),
    ):
        _is_problem(client.get(f"{PF}/R/versions", params={"cursor": cursor}), 400, 422)


def test_cursors_are_strict_about_their_keys(client: TestClient) -> None:
    """A cursor is exactly what the API issued: an unknown key or both directions at once is named, not ignored."""
    assert client.post(PF, json=_body(hg_table(0.8)), headers=WRITE).status_code == 201
    assert client.put("/api/v1/media/water", json={"name": "Water"}, headers=WRITE).status_code in (200, 201)
    first = client.get("/api/v1/media", params={"limit": 1}).json()
    issued = first["next_cursor"]
    assert issued and client.get("/api/v1/media", params={"limit": 1, "cursor": issued}).status_code == 200
    for cursor, words in (
        (_cursor({"after": "m1", "x": [1, 2]}), "unknown key(s) 'x'"),
        (_cursor({"after": "m1", "before": "m2"}), "both 'after' and 'before'"),
        (_cursor({"before": 2}), "unknown key(s) 'before'"),  # the other list's cursor
        (_cursor({}), "is not one this API issued"),
        (_cursor(["after", "m1"]), "is not one this API issued"),
    ):
        r = client.get("/api/v1/media", params={"cursor": cursor})
        _is_problem(r, 400, 422)
        assert words in r.json()["detail"], (cursor, r.json())
    r = client.get(f"{PF}/R/versions", params={"cursor": _cursor({"before": 2, "after": "milk"})})
    _is_problem(r, 400, 422)
    assert "both 'after' and 'before'" in r.json()["detail"]
    r = client.get(f"{PF}/R/versions", params={"cursor": _cursor({"before": 2, "limit": 500})})
    _is_problem(r, 400, 422)
    assert "unknown key(s) 'limit'" in r.json()["detail"]


# ---------------------------------------------------------------- limits


def _raw_post(port: int, path: str, headers: dict[str, str], body: bytes = b"") -> tuple[int, bytes]:
    """Send the headers (and ``body``, possibly far less than Content-Length says); read the answer."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        head = "".join(f"{k}: {v}\r\n" for k, v in headers.items())
        s.sendall(f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n{head}\r\n".encode() + body)
        data = b""
        while b"\r\n\r\n" not in data:
            chunk = s.recv(65536)
            if not chunk:
                break
            data += chunk
    return int(data.split(b" ", 2)[1]), data


def test_writes_are_refused_on_their_headers_before_any_body_is_read(sqlite_url: str) -> None:
    app = create_app(
        CatalogueSettings(database_url=sqlite_url, api_tokens=TOKENS), max_body_bytes=1024 * 1024
    )
    with LiveServer(app) as srv:
        big = {"Content-Type": "application/json", "Content-Length": str(100 * 1024 * 1024)}
        status, data = _raw_post(srv.port, PF, big)  # not one byte of the 100 MB follows
        assert status == 401 and b"application/problem+json" in data
        status, data = _raw_post(srv.port, PF, {**big, **WRITE})
        assert status == 413 and b"application/problem+json" in data
        with httpx.Client(base_url=srv.url, headers=WRITE) as http:

            def stream() -> Iterator[bytes]:  # chunked: no Content-Length to refuse on
                for _ in range(40):
                    yield b" " * 65536

            r = http.post(PF, content=stream(), headers={"Content-Type": "application/json"})
            _is_problem(r, 413)
            assert http.get("/healthz").status_code == 200


def test_a_body_exactly_at_the_cap_is_accepted_and_one_byte_more_is_not(sqlite_url: str) -> None:
    body = json.dumps(_body(hg_table(0.8, n=181))).encode()
    cap = len(body) + 1000
    at_cap = body + b" " * (cap - len(body))  # JSON whitespace: the same request, exactly the cap long
    app = create_app(CatalogueSettings(database_url=sqlite_url, api_tokens=TOKENS), max_body_bytes=cap)
    with LiveServer(app) as srv, httpx.Client(base_url=srv.url, headers={**WRITE, "Content-Type": "application/json"}) as http:
        _is_problem(http.post(PF, content=at_cap + b" "), 413)
        _is_problem(http.post(PF, content=iter([at_cap[: cap // 2], at_cap[cap // 2 :] + b" "])), 413)
        assert http.get(f"{PF}/R").status_code == 404, "nothing of a refused body is stored"
        r = http.post(PF, content=at_cap)
        assert r.status_code == 201 and r.json()["items"][0]["version"] == 1
        r = http.post(PF, content=iter([at_cap[: cap // 2], at_cap[cap // 2 :]]))  # chunked, at the cap
        assert r.status_code == 200 and r.json()["items"][0]["created"] is False


def test_table_length_is_capped_and_derived_views_of_the_largest_table_answer(client: TestClient) -> None:
    n = MAX_TABLE_POINTS + 1
    theta = np.linspace(0.0, 1.0, n)
    over = PhaseFunctionTable(channel="R", theta=theta.tolist(), values=_hg(0.9, theta).tolist(), g=0.9)
    r = client.post(PF, json=_body(over), headers=WRITE)
    _is_problem(r, 413)
    assert str(MAX_TABLE_POINTS) in r.json()["detail"]
    client.app.state.catalogue.publish(
        "milk",
        [
            hg_table(0.8, n=MAX_TABLE_POINTS),
        ],
    )  # type: ignore[attr-defined]
    client.app.state.catalogue.publish("milk", [hg_table(0.81, n=MAX_TABLE_POINTS)])  # type: ignore[attr-defined]
    assert client.get(f"{PF}/R/diff", params={"from": "1", "to": "2"}).status_code == 200
    png = client.get(f"{PF}/R/plot.png")
    assert png.status_code == 200 and png.content[:4] == b"\x89PNG"


# ---------------------------------------------------------------- settings


def test_a_malformed_token_setting_names_the_field_never_the_token(monkeypatch: pytest.MonkeyPatch) -> None:
    secret = "Xk3pQ9-very-secret-token"
    monkeypatch.setenv("PHASECAT_API_TOKENS", f"{secret}:read,wirte")
    with pytest.raises(SettingsError) as info:
        load_settings()
    message = str(info.value)
    assert "PHASECAT_API_TOKENS" in message and "wirte" in message and secret not in message
    with pytest.raises(SettingsError) as info:
        create_app()
    assert secret not in str(info.value) and secret not in repr(info.value.__cause__)


def _serve_command(port: int, tmp_path: Path) -> list[str]:
    """``phasecat catalogue serve`` on ``port`` over a fresh SQLite database in ``tmp_path``."""
    return [sys.executable, "-m", "phasecat.services.cli", "catalogue", "serve", "--port", str(port),
            "--database-url", f"sqlite:///{tmp_path / 'c.sqlite'}"]


def test_the_serve_command_reports_a_bad_token_setting_in_one_line_without_it(tmp_path: Path) -> None:
    secret = "Zq8-another-secret"
    env = {**os.environ, "PHASECAT_API_TOKENS": f"{secret}:admin"}
    done = subprocess.run(_serve_command(free_port(), tmp_path), env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode != 0
    assert "PHASECAT_API_TOKENS" in done.stderr and secret not in done.stderr + done.stdout
    assert "Traceback" not in done.stderr


# ---------------------------------------------------------------- HTTP hygiene


@pytest.fixture
def served(tmp_path: Path) -> Iterator[str]:
    """``phasecat catalogue serve`` as users run it (a subprocess), on a fresh SQLite database."""
    port = free_port()
    env = {**os.environ, "PHASECAT_API_TOKENS": TOKENS}
    proc = subprocess.Popen(_serve_command(port, tmp_path), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(f"{url}/healthz", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert proc.poll() is None and time.monotonic() < deadline, "catalogue serve did not start"
            time.sleep(0.1)
        yield url
    finally:
        proc.terminate()
        proc.wait(timeout=15)


def test_served_responses_carry_security_headers_and_no_server_name(served: str) -> None:
    with httpx.Client(base_url=served) as http:
        for path in ("/healthz", "/", "/api/v1/media", "/api/v1/media/none", "/docs"):
            r = http.get(path)
            assert "server" not in r.headers, (path, r.headers.get("server"))
            assert r.headers["x-content-type-options"] == "nosniff", path
            assert (
                r.headers["x-frame-options"] == "DENY"
                and "frame-ancestors 'none'" in r.headers["content-security-policy"]
            )
            assert r.headers["referrer-policy"] == "no-referrer", path


def test_docs_load_swagger_ui_from_the_app_not_a_cdn(served: str) -> None:
    """Swagger UI 5 (OpenAPI 3.1; 4.x rendered a blank page), its files from the app with their types,
    cached by digest; the page's CSP allows nothing inline and nothing from elsewhere."""
    types = {".js": "text/javascript", ".css": "text/css", ".png": "image/png"}
    with httpx.Client(base_url=served) as http:
        page = http.get("/docs")
        assert page.status_code == 200 and "swagger" in page.text.lower()
        assert page.headers["cache-control"] == "no-cache"
        csp = page.headers.get_list("content-security-policy")
        assert len(csp) == 1 and "'unsafe" not in csp[0] and "script-src 'self';" in csp[0], csp
        assert "<script>" not in page.text, "no inline script"
        refs = re.findall(r"""(?:src|href)=["']([^"']+)["']""", page.text)
        assert refs and all(ref.startswith("/") for ref in refs), refs
        assert "cdn" not in page.text.lower()
        for ref in refs:
            asset = http.get(ref)
            assert asset.status_code == 200 and len(asset.content) > 100, ref
            suffix = Path(ref.split("?")[0]).suffix
            assert asset.headers["content-type"].startswith(types[suffix]), (ref, asset.headers["content-type"])
            assert asset.headers["cache-control"] == "public, max-age=31536000, immutable", ref
            again = http.get(ref, headers={"if-none-match": asset.headers["etag"]})
            assert again.status_code == 304, ref
            assert http.get(ref.split("?")[0]).headers["cache-control"] == "no-cache", "no digest: revalidate"
        bundle = next(ref for ref in refs if "swagger-ui-bundle.js" in ref)
        version = re.search(rb'PACKAGE_VERSION:"(\d+)\.\d+\.\d+"', http.get(bundle).content)
        assert version is not None and int(version.group(1)) >= 5, "Swagger UI 5 or later reads OpenAPI 3.1"
        assert http.get("/openapi.json").json()["openapi"].startswith("3.1")
        assert http.get("/openapi.json").json()["info"]["title"] == "Phasecat catalogue"


def test_if_match_lists_and_alias_creation(client: TestClient) -> None:
    client.post(PF, json=_body(hg_table(0.8)), headers=WRITE)
    client.post(PF, json=_body(hg_table(0.82)), headers=WRITE)
    created = client.put(f"{PF}/R/aliases/recommended", json={"version": 1}, headers=WRITE)
    assert created.status_code == 201 and created.headers["etag"]
    etag = created.headers["etag"]
    listed = client.put(
        f"{PF}/R/aliases/recommended",
        json={"version": 2},
        headers={**WRITE, "If-Match": f'"alias-r999", {etag}'},
    )
    assert listed.status_code == 200 and listed.json()["version"] == 2
    etag = listed.headers["etag"]
    two_lines = client.put(
        f"{PF}/R/aliases/recommended",
        json={"version": 1},
        headers=[*WRITE.items(), ("If-Match", '"alias-r999"'), ("If-Match", etag)],
    )
    assert two_lines.status_code == 200 and two_lines.json()["version"] == 1
