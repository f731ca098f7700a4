"""A whole medium for renderers: the ``/media/{slug}/export`` route, the local service and the CLI give
the same file, with σt, σs as measured and at the liquid's concentration, and Mitsuba loads the scene file."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from phasecat.pipelines.render import _mi
from phasecat.pipelines.render.export import read_export_csv, read_export_json
from phasecat.schemas import Channel, ChannelCoefficients
from phasecat.schemas.catalogue import MediumCreate
from phasecat.schemas.records import MeasurementConditions
from phasecat.services.catalogue.api import create_app
from phasecat.services.catalogue.local import LocalCatalogue
from phasecat.services.catalogue.repository import Catalogue
from phasecat.services.catalogue.settings import CatalogueSettings
from phasecat.services.cli import main
from phasecat.testing.catalogue import READ, TOKENS, hg_table

GS = {"R": 0.85, "G": 0.8, "B": 0.75}
MEASURED = ChannelCoefficients(sigma_t=0.005, sigma_s=0.0049)


def _catalogue(url: str, *, coefficients: bool = True) -> None:
    cat = Catalogue.from_url(url)
    cat.publish("milk", [hg_table(g, c) for c, g in GS.items()])
    cat.upsert_medium("milk", MediumCreate(
        name="Milk", coefficients={c: MEASURED for c in Channel} if coefficients else {},
        conditions=MeasurementConditions(dilution=400)))


@pytest.fixture
def client(sqlite_url: str) -> Iterator[TestClient]:
    _catalogue(sqlite_url)
    with TestClient(create_app(CatalogueSettings(database_url=sqlite_url, api_tokens=TOKENS))) as c:
        yield c


def test_csv_json_and_mitsuba_from_the_api(client: TestClient, sqlite_url: str) -> None:
    r = client.get("/api/v1/media/milk/export", params={"format": "csv"}, headers=READ)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert 'filename="milk_latest_renderer.csv"' in r.headers["content-disposition"]
    table = read_export_csv(r.content)
    assert table["header"]["sigma_t"] == {c: pytest.approx(2.0) for c in "RGB"}, "400 × the measured σt"
    assert table["header"]["sigma_s_measured"]["G"] == pytest.approx(0.0049)
    assert table["header"]["g"]["R"] > table["header"]["g"]["B"]
    assert np.all(np.diff(table["theta_deg"]) > 0) and all(np.all(p > 0) for p in table["p"].values())

    doc = read_export_json(client.get("/api/v1/media/milk/export", params={"format": "json"}, headers=READ).content)
    assert doc["dilution"] == 400 and doc["dilution_stated"] and doc["versions"] == {"R": 1, "G": 1, "B": 1}

    xml = client.get("/api/v1/media/milk/export", headers=READ)  # mitsuba is the default
    assert xml.status_code == 200 and xml.headers["content-type"].startswith("application/xml")
    assert xml.content == LocalCatalogue(sqlite_url).export_medium("milk", "mitsuba"), "the same file either way"
    mi = _mi()
    scene = mi.load_string(xml.content.decode("utf-8"))  # the three media parse and instantiate
    assert scene is not None
    metres = client.get("/api/v1/media/milk/export", params={"unit_mm": 1000}, headers=READ).content.decode()
    assert '<float name="scale" value="1000"/>' in metres
    again = client.get("/api/v1/media/milk/export", headers={**READ, "If-None-Match": xml.headers["etag"]})
    assert again.status_code == 304


def test_refusals_name_what_is_missing(sqlite_url: str) -> None:
    _catalogue(sqlite_url, coefficients=False)
    with TestClient(create_app(CatalogueSettings(database_url=sqlite_url, api_tokens=TOKENS))) as c:
        r = c.get("/api/v1/media/milk/export", headers=READ)
        assert r.status_code == 409 and "no σt, σs for channel(s) R, G, B" in r.json()["detail"]
        assert c.get("/api/v1/media/milk/export", params={"format": "npz"}, headers=READ).status_code == 422
        assert c.get("/api/v1/media/nope/export", headers=READ).status_code == 404


def test_the_cli_writes_the_whole_medium_without_a_channel(
    sqlite_url: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _catalogue(sqlite_url)
    base = ["--database-url", sqlite_url]
    target = tmp_path / "milk.xml"
    assert main(["catalogue", "export", "milk", "--format", "mitsuba", "--out", str(target), *base]) == 0
    assert target.read_bytes() == LocalCatalogue(sqlite_url).export_medium("milk", "mitsuba")
    assert target.read_text().count('<medium type="homogeneous"') == 3
    capsys.readouterr()
    assert main(["catalogue", "export", "milk", "--format", "csv", *base]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "theta_deg,p_R,p_G,p_B" in lines and any(ln.startswith("# dilution=400") for ln in lines)
    assert main(["catalogue", "export", "milk", "--format", "npz", *base]) == 2
    assert "--channel" in capsys.readouterr().err
