"""A medium's measurement conditions: stored on the medium (migration 0003), set by
``phasecat catalogue medium set --conditions KEY=VALUE … / --conditions-file``, served by the API.
Both databases."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from phasecat.schemas.catalogue import MediumCreate
from phasecat.services.catalogue import db as catalogue_db
from phasecat.services.catalogue.api import create_app
from phasecat.services.catalogue.repository import Catalogue
from phasecat.services.catalogue.settings import CatalogueSettings
from phasecat.services.cli import main
from phasecat.testing.catalogue import TOKENS, WRITE


def test_conditions_are_set_merged_and_removed_from_the_command_line(
    db_url: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["--database-url", db_url]
    assert main(["catalogue", "medium", "set", "milk", "--name", "Whole milk",
                 "--conditions", "dilution=400", "temperature_c=20.5", "base=whole milk, 3.5 % fat", *base]) == 0
    assert "conditions=temperature_c=20.5,dilution=400,base=whole milk, 3.5 % fat" in capsys.readouterr().out
    cat = Catalogue.from_url(db_url)
    c = cat.get_medium("milk").conditions
    assert c is not None and (c.dilution, c.temperature_c, c.base) == (400.0, 20.5, "whole milk, 3.5 % fat")

    extra = tmp_path / "conditions.json"
    extra.write_text(json.dumps({"camera": "Sony A7 III, 50 mm", "dilution": 200}), encoding="utf-8")
    assert main(["catalogue", "medium", "set", "milk", "--conditions-file", str(extra),
                 "--conditions", "temperature_c=", *base]) == 0
    c = cat.get_medium("milk").conditions
    assert c is not None and c.model_dump(exclude_none=True) == {
        "dilution": 200.0, "base": "whole milk, 3.5 % fat", "camera": "Sony A7 III, 50 mm"}, (
        "the file updates the current conditions, KEY= removes one")

    assert main(["catalogue", "medium", "set", "milk", "--tags", "dairy", *base]) == 0
    assert cat.get_medium("milk").conditions == c, "other fields leave the conditions as they were"

    for bad, words in ((["dilution=0.5"], ("dilution", "≥ 1")), (["colour=red"], ("colour",)),
                       (["dilution"], ("KEY=VALUE",)), (["temperature_c=warm"], ("temperature_c", "warm"))):
        assert main(["catalogue", "medium", "set", "milk", "--conditions", *bad, *base]) == 2
        err = capsys.readouterr().err
        assert all(w in err for w in words) and "Traceback" not in err, err
    assert cat.get_medium("milk").conditions == c, "a refused value changes nothing"

    assert main(["catalogue", "medium", "set", "milk", "--conditions", "dilution=", "base=", "camera=", *base]) == 0
    assert cat.get_medium("milk").conditions is None, "no field left: no conditions recorded"


def test_the_api_serves_and_checks_a_mediums_conditions(db_url: str) -> None:
    with TestClient(create_app(CatalogueSettings(database_url=db_url, api_tokens=TOKENS))) as client:
        body = {"name": "Red wine", "conditions": {"dilution": 50, "temperature_c": 18, "notes": "decanted"}}
        assert client.put("/api/v1/media/wine", json=body, headers=WRITE).status_code == 201
        got = client.get("/api/v1/media/wine").json()["conditions"]
        assert {k: v for k, v in got.items() if v is not None} == {
            "dilution": 50.0, "temperature_c": 18.0, "notes": "decanted"}
        page = client.get("/media/wine").text
        assert 'id="conditions"' in page and "dilution 1 : 50 · 18 °C · decanted" in page
        listed = client.get("/api/v1/media", params={"q": "wine"}).json()["items"][0]
        assert listed["conditions"]["dilution"] == 50.0
        nul = {"name": "Red wine", "conditions": {"notes": "bad\u0000byte"}}
        r = client.put("/api/v1/media/wine", json=nul, headers=WRITE)
        assert r.status_code == 400 and "conditions.notes" in r.json()["detail"]
        r = client.put("/api/v1/media/wine", json={"name": "Red wine", "conditions": {"dilution": 0.1}}, headers=WRITE)
        assert r.status_code == 422
        assert client.get("/api/v1/media/wine").json()["conditions"]["notes"] == "decanted"


def test_media_recorded_before_the_conditions_column_survive_the_migration(db_url: str) -> None:
    catalogue_db.upgrade(db_url, "0002")
    engine = catalogue_db.get_engine(db_url)
    with engine.begin() as conn:
        conn.execute(text(
            "INSERT INTO catalogue_media (slug, name, coefficients, created_at, updated_at) "
            "VALUES ('old-milk', 'Old milk', '{}', CURRENT_TIMESTAMP, CURRENT_TIMESTAMP)"))
    catalogue_db.upgrade(db_url)
    cat = Catalogue(engine)
    old = cat.get_medium("old-milk")
    assert old.name == "Old milk" and old.conditions is None
    cat.upsert_medium("old-milk", MediumCreate(name="Old milk", conditions={"dilution": 10}))  # type: ignore[arg-type]
    assert cat.get_medium("old-milk").conditions.dilution == 10.0  # type: ignore[union-attr]
