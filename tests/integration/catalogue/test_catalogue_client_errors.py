"""The Python client's typed errors (``phasecat.catalogue``): against a live catalogue server (401, 403, 404,
4xx with the problem's detail), a closed port, a server that never answers and one that answers 5xx.

Every message is one line naming the URL and what to do; no token in it."""

from __future__ import annotations

import json
import pickle
import socket
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

import phasecat
from phasecat.schemas.catalogue import MediumCreate
from phasecat.services.catalogue.api import create_app
from phasecat.services.catalogue.errors import Conflict, PreconditionFailed
from phasecat.services.catalogue.settings import CatalogueSettings
from phasecat.testing.catalogue import TOKENS, LiveServer, free_port, hg_table

cat = phasecat.catalogue
WRITER, READER = "writer-token-7f3a", "reader-token-91c2"


def _one_line(exc: BaseException, *parts: str) -> str:
    text = str(exc)
    assert "\n" not in text and text.strip() == text, text
    for part in parts:
        assert part in text, (part, text)
    assert WRITER not in text and READER not in text
    return text


def test_every_error_is_exported_from_phasecat_catalogue() -> None:
    for name in ("CatalogueError", "CatalogueUnavailable", "NotFound", "Unauthorized", "Forbidden",
                 "InvalidRequest", "CatalogueClientError", "Client"):
        assert name in cat.__all__ and hasattr(cat, name), name
    assert cat.Client is cat.CatalogueClient
    for name in ("CatalogueUnavailable", "NotFound", "Unauthorized", "Forbidden", "InvalidRequest"):
        assert issubclass(getattr(cat, name), cat.CatalogueError), name


@pytest.fixture
def server(sqlite_url: str) -> Iterator[str]:
    app = create_app(CatalogueSettings(database_url=sqlite_url, api_tokens=TOKENS,
                                       catalogue_read_requires_token=True))
    with LiveServer(app) as srv:
        with cat.Client(srv.url, token=WRITER) as c:
            c.put_medium("milk", MediumCreate(name="Whole milk"))
        yield srv.url


def test_answers_of_a_live_server_are_typed(server: str) -> None:
    with cat.Client(server, token=WRITER) as c:
        with pytest.raises(cat.NotFound) as nf:
            c.get_medium("no-such-medium")
        assert isinstance(nf.value, cat.CatalogueClientError) and nf.value.status == 404
        assert str(pickle.loads(pickle.dumps(nf.value))) == str(nf.value)
        _one_line(nf.value, f"{server}/api/v1/media/no-such-medium", "404", "no medium 'no-such-medium'",
                  "phasecat catalogue ls")

        from phasecat.schemas.catalogue import PublishRequest

        c.publish("milk", PublishRequest(tables=[hg_table(0.8, "R")]))
        c.publish("milk", PublishRequest(tables=[hg_table(0.7, "R", seed=1)]))
        _alias, etag = c.get_alias("milk", "R", "latest")
        c.move_alias("milk", "R", "latest", 1, etag=etag)
        with pytest.raises(cat.InvalidRequest) as stale:
            c.move_alias("milk", "R", "latest", 2, etag=etag)  # the ETag is no longer current
        assert isinstance(stale.value, PreconditionFailed) and stale.value.status == 412
        _one_line(stale.value, "PUT", f"{server}/api/v1/media/milk/phase-functions/R/aliases/latest", "412",
                  "ETag")
        with pytest.raises(cat.InvalidRequest) as retracted:
            c.retract("milk", "R", 1, "bad frame")
            c.publish_draft("milk", "R", 1)  # a retracted version cannot be published again
        assert isinstance(retracted.value, Conflict) and retracted.value.status == 409
        detail = retracted.value.problem["detail"]
        assert detail and detail in str(retracted.value)
        with pytest.raises(cat.InvalidRequest) as bad:
            c.export("milk", "R", "no-such-format")
        assert bad.value.status is not None and 400 <= bad.value.status < 500
        _one_line(bad.value, "format=no-such-format", str(bad.value.status), "fix the request")

    with cat.Client(server, token=None) as anonymous:
        anonymous.http.headers.pop("Authorization", None)
        with pytest.raises(cat.Unauthorized) as unauth:
            anonymous.get_medium("milk")
        assert unauth.value.status == 401
        _one_line(unauth.value, f"{server}/api/v1/media/milk", "401", "PHASECAT_API_TOKEN")

    with cat.Client(server, token=READER) as reader:
        with pytest.raises(cat.Forbidden) as forbidden:
            reader.put_medium("milk", MediumCreate(name="renamed"))
        assert forbidden.value.status == 403 and not isinstance(forbidden.value, cat.InvalidRequest)
        _one_line(forbidden.value, "PUT", f"{server}/api/v1/media/milk", "403", "write access")


def test_a_closed_port_is_unavailable_after_the_retries() -> None:
    url = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    with cat.Client(url, retries=2, retry_pause_s=0.01) as c, pytest.raises(cat.CatalogueUnavailable) as info:
        c.list_media()
    exc = info.value
    assert exc.status is None and exc.tries == 3 and isinstance(exc, cat.CatalogueError)
    copy = pickle.loads(pickle.dumps(exc))
    assert type(copy) is type(exc) and str(copy) == str(exc) and copy.url == exc.url
    _one_line(exc, f"GET {url}/api/v1/media", "cannot connect", "after 3 tries", "phasecat catalogue serve",
              "PHASECAT_CATALOGUE_URL")


def test_a_server_that_never_answers_times_out() -> None:
    """A socket that accepts connections (the kernel's backlog) and never answers: a read timeout; a GET is
    tried again, a POST (which the server may have acted on) is not."""
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(16)
        url = f"http://127.0.0.1:{listener.getsockname()[1]}"
        with cat.Client(url, timeout=0.3, retries=1, retry_pause_s=0.01) as c:
            with pytest.raises(cat.CatalogueUnavailable) as get:
                c.get_medium("milk")
            assert get.value.tries == 2
            _one_line(get.value, f"{url}/api/v1/media/milk", "read timed out", "after 2 tries")
            from phasecat.schemas.catalogue import PublishRequest

            with pytest.raises(cat.CatalogueUnavailable) as post:
                c.publish("milk", PublishRequest(tables=[hg_table(0.8, "R")]))
            assert post.value.tries == 1
            _one_line(post.value, f"POST {url}/api/v1/media/milk/phase-functions", "read timed out")


class _Failing(BaseHTTPRequestHandler):
    """Answers every request 503 with a problem document and counts them."""

    seen: list[str] = []

    def _fail(self) -> None:
        type(self).seen.append(self.command)
        body = json.dumps({"type": "about:blank", "title": "Service Unavailable", "status": 503,
                           "detail": "the object store is unreachable"}).encode()
        self.send_response(503)
        self.send_header("Content-Type", "application/problem+json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    do_GET = do_POST = _fail

    def log_message(self, format: str, *args: object) -> None:  # noqa: A002 — the base class's name
        pass


def test_5xx_is_retried_then_unavailable() -> None:
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), _Failing)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{httpd.server_address[1]}"
    try:
        _Failing.seen = []
        with cat.Client(url, retries=2, retry_pause_s=0.01) as c:
            with pytest.raises(cat.CatalogueUnavailable) as get:
                c.get_all_channels("milk")
            assert _Failing.seen == ["GET"] * 3 and get.value.status == 503 and get.value.tries == 3
            _one_line(get.value, f"{url}/api/v1/media/milk/phase-functions", "503",
                      "the object store is unreachable", "after 3 tries")
            from phasecat.schemas.catalogue import PublishRequest

            _Failing.seen = []
            with pytest.raises(cat.CatalogueUnavailable):
                c.publish("milk", PublishRequest(tables=[hg_table(0.8, "R")]))
            assert _Failing.seen == ["POST"]  # an answered POST is never repeated
    finally:
        httpd.shutdown()
        httpd.server_close()
