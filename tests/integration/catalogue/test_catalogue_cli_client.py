"""``phasecat catalogue …`` in embedded mode and against a live server; the Python client; the publisher."""

from __future__ import annotations

import json
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from phasecat.schemas import Channel, ExtractionResult, Provenance, RigCalibration
from phasecat.schemas.catalogue import MediumCreate, PublishRequest
from phasecat.services.catalogue import exports
from phasecat.services.catalogue.api import create_app
from phasecat.services.catalogue.client import CatalogueClient, CatalogueClientError
from phasecat.services.catalogue.publish import publish_extraction_result
from phasecat.services.catalogue.repository import Catalogue
from phasecat.services.catalogue.settings import CatalogueSettings
from phasecat.services.catalogue.snapshot import write_static_snapshot
from phasecat.services.cli import main
from phasecat.testing.catalogue import TOKENS, LiveServer, hg_table


def _result(g: float = 0.8, **over: object) -> ExtractionResult:
    kw: dict[str, object] = {
        "method": "inverse",
        "channels": [hg_table(g, "R"), hg_table(g - 0.05, "G"), hg_table(g - 0.1, "B")],
        "medium": "milk",
        "campaign": "spring",
        "algorithm_version": "1.0",
        "calibration": RigCalibration(rig_id="rig-a", depth_mm=50, pixel_pitch_mm=0.1),
        "result_key": "c" * 64,
        "provenance": Provenance(source="extraction", method="inverse", frame_sha256=["a" * 64]),
    }
    kw.update(over)
    return ExtractionResult(**kw)  # type: ignore[arg-type]


def test_publish_extraction_result_is_idempotent(db_url: str) -> None:
    first = publish_extraction_result(_result(), database_url=db_url, medium_name="Whole milk")
    assert [(v.channel, v.version, v.status.value, v.created) for v in first] == [
        (Channel.R, 1, "draft", True), (Channel.G, 1, "draft", True), (Channel.B, 1, "draft", True)
    ]
    again = publish_extraction_result(_result(), database_url=db_url)
    assert not any(v.created for v in again) and [v.version for v in again] == [1, 1, 1]
    pub = publish_extraction_result(_result(0.85, result_key="d" * 64), database_url=db_url, status="published")
    assert [v.version for v in pub] == [2, 2, 2]
    cat = Catalogue.from_url(db_url)
    assert cat.get_medium("milk").name == "Whole milk"
    v = cat.get_version("milk", Channel.G, "latest")
    assert v.version == 2 and v.measurement is not None
    assert v.measurement.frame_sha256 == ["a" * 64] and v.measurement.campaign == "spring"
    with pytest.raises(ValueError, match="medium is None"):
        publish_extraction_result(_result(medium=None), database_url=db_url)
    with pytest.raises(ValueError, match="status"):
        publish_extraction_result(_result(), database_url=db_url, status="final")


def test_cli_in_embedded_mode(sqlite_url: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "result.json"
    src.write_text(_result().model_dump_json())
    base = ["--database-url", sqlite_url]
    assert main(["catalogue", "publish", str(src), "--name", "Whole milk", *base]) == 0
    assert "milk R v1 [published] created" in capsys.readouterr().out
    assert main(["catalogue", "publish", str(src), *base]) == 0
    assert "already present" in capsys.readouterr().out
    req = PublishRequest(tables=[hg_table(0.7, "R")])
    (tmp_path / "req.json").write_text(req.model_dump_json())
    assert main(["catalogue", "publish", str(tmp_path / "req.json"), "--medium", "milk", *base]) == 0
    capsys.readouterr()

    assert main(["catalogue", "ls", "-q", "milk", *base]) == 0
    assert re.search(r"^milk\s+Whole milk", capsys.readouterr().out, re.M)
    assert main(["catalogue", "get", "milk", "R", "--json", *base]) == 0
    assert json.loads(capsys.readouterr().out)["version"] == 2
    assert main(["catalogue", "get", "milk", *base]) == 0
    assert len(capsys.readouterr().out.strip().splitlines()) == 3
    assert main(["catalogue", "history", "milk", "R", *base]) == 0
    out = capsys.readouterr().out
    assert out.index("v2") < out.index("v1")
    assert main(["catalogue", "history", "milk", "R", "--status", "draft", *base]) == 0
    assert "no draft version of this channel (--status all lists every one)" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["catalogue", "history", "milk", "R", "--status", "final", *base])
    assert "--status: invalid choice: 'final'" in capsys.readouterr().err
    assert main(["catalogue", "diff", "milk", "R", "1", "2", *base]) == 0
    assert "v1 → v2" in capsys.readouterr().out
    target = tmp_path / "milk.xml"
    assert main(["catalogue", "export", "milk", "R", "-f", "mitsuba", "--version", "1", "--n", "101", "-o", str(target), *base]) == 0
    assert len(exports.read_mitsuba(target.read_bytes())) == 101
    assert main(["catalogue", "get", "nothing-here", *base]) == 2
    assert "no medium 'nothing-here'" in capsys.readouterr().err


def test_client_and_cli_against_a_live_server(sqlite_url: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    app = create_app(CatalogueSettings(database_url=sqlite_url, api_tokens=TOKENS))
    with LiveServer(app) as srv:
        with CatalogueClient(srv.url, token="writer-token-7f3a") as c:
            assert c.healthy()
            c.put_medium("milk", MediumCreate(name="Whole milk", tags=["dairy"]))
            assert [v.version for v in c.publish("milk", _result())] == [1, 1, 1]
            assert [v.created for v in c.publish("milk", _result())] == [False] * 3
            c.publish("milk", _result(0.7, result_key="e" * 64))
            assert [m.slug for m in c.list_media(tag="dairy")] == ["milk"]
            assert c.get_phase_function("milk", "B").version == 2
            assert [v.version for v in c.history("milk", "B", page_size=1)] == [2, 1]
            assert len(c.get_all_channels("milk", version=1).channels) == 3
            alias, etag = c.get_alias("milk", "R", "latest")
            moved = c.move_alias("milk", "R", "latest", 1, etag=etag)
            assert moved.version == 1 and moved.revision == alias.revision + 1
            with pytest.raises(CatalogueClientError) as info:
                c.move_alias("milk", "R", "latest", 2, etag=etag)
            assert info.value.status == 412
            assert c.retract("milk", "G", 1, "bad frame").status.value == "retracted"
            npz = exports.read_npz(c.export("milk", "G", "npz", version=1))
            assert npz["metadata"]["status"] == "retracted"
            d = c.diff("milk", "R", 1, 2)
            assert d.max_abs_z is not None and d.max_abs_z > 1
        with CatalogueClient(srv.url, token="reader-token-91c2") as ro, pytest.raises(CatalogueClientError) as info:
            ro.publish("milk", _result(0.6, result_key="f" * 64))
        assert info.value.status == 403 and "reader-token" not in str(info.value)

        src = tmp_path / "r.json"
        src.write_text(_result(0.65, result_key="9" * 64).model_dump_json())
        assert main(["catalogue", "publish", str(src), "--url", srv.url, "--token", "writer-token-7f3a", "--status", "draft"]) == 0
        assert "milk R v3 [draft] created" in capsys.readouterr().out
        # history lists the published versions unless --status says otherwise
        assert main(["catalogue", "history", "milk", "R", "--url", srv.url]) == 0
        lines = capsys.readouterr().out.splitlines()
        assert re.match(r"v2\s+published", lines[0]) and not any("draft" in line for line in lines), lines
        assert main(["catalogue", "history", "milk", "R", "--url", srv.url, "--status", "all"]) == 0
        assert re.match(r"v3\s+draft", capsys.readouterr().out.splitlines()[0])
        assert main(["catalogue", "history", "milk", "R", "--url", srv.url, "--status", "draft", "--json"]) == 0
        assert [v["version"] for v in json.loads(capsys.readouterr().out)] == [3]
        with CatalogueClient(srv.url) as c:
            assert [v.version for v in c.history("milk", "R")] == [2, 1]
            assert [v.version for v in c.history("milk", "R", status="draft")] == [3]
            assert [v.version for v in c.history("milk", "R", status="all", page_size=1)] == [3, 2, 1]
            assert [v.version for v in c.history("milk", "G", status="retracted")] == [1]
        assert main(["catalogue", "publish", str(src), "--url", srv.url]) == 2
        assert "401" in capsys.readouterr().err


class _Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.links: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for k, v in attrs:
            if k in ("href", "src") and v:
                self.links.append(v)


def test_static_snapshot_links_resolve(sqlite_url: str, tmp_path: Path) -> None:
    cat = Catalogue.from_url(sqlite_url)
    cat.upsert_medium("milk", MediumCreate(name="Whole milk", tags=["dairy"]))
    cat.publish("milk", [hg_table(0.8, "R"), hg_table(0.7, "G"), hg_table(0.6, "B")])
    cat.publish("milk", [hg_table(0.82, "R")], status="draft")
    cat.upsert_medium("wine", MediumCreate(name="Red wine"))
    out = tmp_path / "snap"
    index = write_static_snapshot(sqlite_url, out)
    assert index == out / "index.html"
    pages = [index, out / "media/milk/index.html", out / "media/wine/index.html"]
    checked = 0
    for page in pages:
        parser = _Links()
        parser.feed(page.read_text())
        for link in parser.links:
            target = (page.parent / link).resolve()
            assert target.is_file(), f"{page.relative_to(out)} links to missing {link}"
            checked += 1
    assert checked >= 2 + 4 * 6, checked  # 4 versions × (plot + 5 exports), plus page links
    assert (out / "media/milk/plot.png").read_bytes()[:4] == b"\x89PNG"
    snippet = (out / "media/milk/R/v2.xml").read_bytes()
    values = exports.read_mitsuba(snippet)
    assert f"grid of {len(values)} points".encode() in snippet and np.all(values > 0)
