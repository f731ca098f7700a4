"""One scenario through the catalogue service interface, against the database and against a live server.

Publish, a re-extraction-style publish naming its parent, a combination-style publish naming per-rig
parents, lineage, parents, history: :class:`LocalCatalogue` (the repository on SQLite or PostgreSQL) and
:class:`CatalogueClient` (HTTP, a real uvicorn server) give identical typed answers.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from phasecat.schemas import Channel, ExtractionResult, Provenance, RigCalibration
from phasecat.schemas.catalogue import MediumCreate, PublishRequest
from phasecat.schemas.lineage import LineageEdge, ReextractedSet, VersionRef, source_frame_set
from phasecat.services.catalogue import db as catalogue_db
from phasecat.services.catalogue.api import create_app
from phasecat.services.catalogue.client import CatalogueClient, CatalogueClientError
from phasecat.services.catalogue.errors import NotFound
from phasecat.services.catalogue.factory import open_catalogue
from phasecat.services.catalogue.local import LocalCatalogue
from phasecat.services.catalogue.service import CatalogueService
from phasecat.services.catalogue.settings import CatalogueSettings
from phasecat.services.commands.lineage import lineage as lineage_command
from phasecat.services.reextract import parent_versions_of
from phasecat.testing.catalogue import TOKENS, LiveServer, hg_table

WRITER = "writer-token-7f3a"
RX_REASON = "method exact instead of inverse"
COMBINED_REASON = "inverse-variance combination of rig-a over their common measured range; excluded: rig-b"


def _result(g: float, rig: str, key: str) -> ExtractionResult:
    return ExtractionResult(
        method="inverse",
        channels=[hg_table(g, "R"), hg_table(g - 0.05, "G"), hg_table(g - 0.1, "B")],
        medium="milk",
        campaign="spring",
        algorithm_version="1.0",
        calibration=RigCalibration(rig_id=rig, depth_mm=50, pixel_pitch_mm=0.1),
        result_key=key,
        provenance=Provenance(source="extraction", method="inverse", frame_sha256=["a" * 64], rig_id=rig),
    )


def _request(g: float, seed: int, prov: Provenance, **kw: Any) -> PublishRequest:
    table = hg_table(g, "G", seed=seed).model_copy(update={"provenance": prov})
    return PublishRequest(tables=[table], provenance=prov, campaign="spring", **kw)


# Built once: both implementations publish byte-identical bodies (the provenance's created_at included).
FIRST = _result(0.8, "rig-a", "a" * 64)
SECOND = _result(0.82, "rig-b", "b" * 64)
REEXTRACTED = _request(0.79, 5, Provenance(source="extraction", method="exact", rig_id="rig-a", reason=RX_REASON,
                                           parents=[{"channel": "G", "version": 1}]), parent_version={Channel.G: 1})
COMBINED = _request(0.8, 6, Provenance(
    source="combination", method="inverse-variance", reason=COMBINED_REASON,
    parents=[{"channel": "G", "version": 1, "rig_id": "rig-a", "role": "combined"},
             {"channel": "G", "version": 2, "rig_id": "rig-b", "role": "excluded"},
             {"channel": "R", "version": 2, "rig_id": "rig-b", "role": "excluded"}]),
    parameters={"rigs": ["rig-a"], "flagged": ["rig-b"]})


@contextmanager
def service_of(kind: str, database_url: str) -> Iterator[CatalogueService]:
    """The catalogue service of ``database_url``: the database itself, or a client of a live server on it."""
    if kind == "local":
        yield LocalCatalogue(database_url)
        return
    with LiveServer(create_app(CatalogueSettings(database_url=database_url, api_tokens=TOKENS))) as srv:
        with CatalogueClient(srv.url, token=WRITER) as client:
            yield client


def ref(version: int, channel: str = "G") -> VersionRef:
    return VersionRef(medium="milk", channel=Channel(channel), version=version)


def scenario(svc: CatalogueService) -> dict[str, Any]:
    """Publish, re-extract, combine, read back; every answer typed."""
    out: dict[str, Any] = {"medium": svc.put_medium("milk", MediumCreate(name="Whole milk", tags=["dairy"]))}
    out["first"] = svc.publish("milk", FIRST)
    out["again"] = svc.publish("milk", FIRST)
    out["second"] = svc.publish("milk", SECOND)
    out["from_first"] = svc.result_versions("milk", "a" * 64)
    out["reextracted"] = svc.publish("milk", REEXTRACTED, status="draft")
    out["published_draft"] = svc.publish_draft("milk", "G", 3)
    out["combined"] = svc.publish("milk", COMBINED)
    out["retracted"] = svc.retract("milk", Channel.B, 1, "bad frame")
    out["lineage"] = svc.lineage("milk", "G")
    out["lineage_rx"] = svc.lineage("milk", Channel.G, 3)
    out["parents"] = {n: svc.parents("milk", "G", n) for n in (1, 2, 3, 4)}
    out["history"] = svc.history("milk", "G")
    out["latest"] = svc.get_phase_function("milk", "G")
    out["all"] = svc.get_all_channels("milk", version=1)
    out["media"] = svc.list_media(tag="dairy")
    out["diff"] = svc.diff("milk", "G", 1, 3)
    out["unknown_result"] = svc.result_versions("milk", "f" * 64)
    return out


def check(out: dict[str, Any]) -> None:
    """What the scenario must answer, whichever implementation ran it."""
    assert [(v.channel, v.version, v.created) for v in out["first"]] == [(c, 1, True) for c in Channel]
    assert [v.created for v in out["again"]] == [False] * 3 and [v.version for v in out["second"]] == [2] * 3
    assert out["from_first"].versions == [ref(1, c) for c in "RGB"]
    assert [(v.version, v.status.value) for v in out["reextracted"]] == [(3, "draft")]
    assert out["published_draft"].status.value == "published" and out["combined"][0].version == 4
    lin = out["lineage"]
    assert (lin.version, lin.source, lin.reason, lin.parent_version) == (4, "combination", COMBINED_REASON, 3)
    # the stored parents, as they always were; the typed edges beside them
    assert [(p["version"], p["role"]) for p in lin.parents] == [(1, "combined"), (2, "excluded")]
    assert [a["version"] for a in lin.ancestry] == [3, 1]
    assert lin.edges == [
        LineageEdge(parent=ref(1), child=ref(4), kind="combined", reason=COMBINED_REASON, rig_id="rig-a"),
        LineageEdge(parent=ref(2), child=ref(4), kind="excluded", reason=COMBINED_REASON, rig_id="rig-b"),
        LineageEdge(parent=ref(3), child=ref(4), kind="previous", reason=COMBINED_REASON, rig_id="rig-a"),
        LineageEdge(parent=ref(1), child=ref(3), kind="reextracted", reason=RX_REASON, rig_id="rig-a"),
    ]
    rx = out["lineage_rx"]
    assert (rx.method, rx.reason, rx.parents[0]["method"]) == ("exact", RX_REASON, "inverse")
    assert out["parents"][3] == [LineageEdge(parent=ref(1), child=ref(3), kind="reextracted", reason=RX_REASON,
                                             rig_id="rig-a")]
    assert out["parents"][2] == [LineageEdge(parent=ref(1), child=ref(2), kind="previous", rig_id="rig-a")]
    assert out["parents"][1] == [] and out["parents"][4] == lin.edges[:3]
    assert [(v.version, v.parent_version) for v in out["history"]] == [(4, 3), (3, 1), (2, 1), (1, None)]
    assert out["latest"].version == 4 and out["latest"].measurement is not None
    assert out["latest"].measurement.parameters == {"rigs": ["rig-a"], "flagged": ["rig-b"]}
    assert out["retracted"].status.value == "retracted" and len(out["all"].channels) == 3
    assert [m.slug for m in out["media"]] == ["milk"] and out["diff"].to_version == 3
    assert out["unknown_result"].versions == []


_TIMES = {"created_at", "published_at", "retracted_at", "updated_at"}


def _untimed(value: Any) -> Any:
    """JSON data of typed answers without their timestamps (two databases never share a clock)."""
    if hasattr(value, "model_dump"):
        value = value.model_dump(mode="json")
    if isinstance(value, dict):
        return {k: _untimed(v) for k, v in value.items() if k not in _TIMES}
    if isinstance(value, list | tuple):
        return [_untimed(v) for v in value]
    return value


def test_the_same_scenario_gives_the_same_typed_answers_locally_and_over_http(tmp_path: Path) -> None:
    answers = {}
    for kind in ("local", "http"):
        with service_of(kind, f"sqlite:///{tmp_path / kind}.sqlite") as svc:
            assert isinstance(svc, CatalogueService)
            answers[kind] = scenario(svc)
            check(answers[kind])
    assert type(answers["http"]["lineage"]) is type(answers["local"]["lineage"])
    assert _untimed(answers["http"]) == _untimed(answers["local"])


@pytest.mark.parametrize("writer", ["local", "http"])
def test_both_implementations_read_one_catalogue_identically(db_url: str, writer: str) -> None:
    with service_of("http", db_url) as client:
        local = LocalCatalogue(db_url)
        check(scenario(local if writer == "local" else client))
        for name, call in {
            "lineage": lambda s: [s.lineage("milk", "G", v) for v in (1, 2, 3, 4, "latest")],
            "parents": lambda s: [s.parents("milk", "G", v) for v in (1, 2, 3, 4)],
            "history": lambda s: [s.history("milk", c) for c in "RGB"],
            "versions": lambda s: [s.get_phase_function("milk", "G", version=v) for v in (1, 3, "latest")],
            "media": lambda s: (s.list_media(), s.get_medium("milk"), s.get_all_channels("milk")),
            "results": lambda s: [s.result_versions("milk", k) for k in ("a" * 64, "b" * 64, "0" * 64)],
            "diff": lambda s: s.diff("milk", "G", 1, "latest"),
            "export": lambda s: s.export("milk", "G", "csv", version=3),
        }.items():
            assert call(local) == call(client), name
        # re-extraction and ``phasecat lineage`` through either
        assert parent_versions_of(client, "milk", "b" * 64) == parent_versions_of(db_url, "milk", "b" * 64) \
            == {Channel.R: 2, Channel.G: 2, Channel.B: 2}
        assert isinstance(client, CatalogueClient)
        url = str(client.http.base_url)
        assert lineage_command(None, "milk", "G", "latest", url=url) == lineage_command(db_url, "milk", "G", "latest")
        with pytest.raises(NotFound):
            local.lineage("milk", "G", 99)
        with pytest.raises(CatalogueClientError) as info:
            client.lineage("milk", "G", 99)
        assert info.value.status == 404
        with pytest.raises(ValueError, match="no version 99"):
            lineage_command(db_url, "milk", "G", "99")
        with pytest.raises(ValueError, match="404"):
            lineage_command(None, "milk", "G", "99", url=url)


def test_open_catalogue_picks_the_implementation(sqlite_url: str) -> None:
    assert isinstance(open_catalogue(database_url=sqlite_url), LocalCatalogue)
    client = open_catalogue("http://127.0.0.1:9", token="t")
    assert isinstance(client, CatalogueClient)
    client.close()
    with pytest.raises(ValueError, match="database_url"):
        open_catalogue()


def test_stored_parents_of_old_rows_parse_into_edges(sqlite_url: str) -> None:
    """Provenance parents are stored as mappings (any role, channel optional): read as typed edges."""
    svc = LocalCatalogue(sqlite_url)
    svc.publish("milk", FIRST)
    odd = Provenance(source="import", parents=[{"version": 1, "role": "calibration-check"}, {"channel": "G"},
                                               {"channel": "R", "version": 1}])
    svc.publish("milk", _request(0.7, 9, odd))
    assert svc.parents("milk", "G", 2) == [LineageEdge(parent=ref(1), child=ref(2), kind="derived", rig_id="rig-a")]
    assert svc.lineage("milk", "G", 2).parents[0]["role"] == "calibration-check"


def test_reextracted_frame_set_ids_parse() -> None:
    rx = ReextractedSet.of("set-7", "0123456789abcdef" * 4)
    assert rx.frame_set_id == "set-7~rx-0123456789ab"
    assert ReextractedSet.parse(rx.frame_set_id) == rx and ReextractedSet.parse("set-7") is None
    assert source_frame_set(rx.frame_set_id) == "set-7" == source_frame_set("set-7")


def test_head_revision_is_the_migrations_head() -> None:
    """Opening a current catalogue skips Alembic by comparing with HEAD_REVISION: it must be the real head."""
    from alembic.script import ScriptDirectory

    script = ScriptDirectory.from_config(catalogue_db.alembic_config("sqlite://"))
    assert script.get_heads() == [catalogue_db.HEAD_REVISION]


def test_a_current_catalogue_opens_without_alembic(sqlite_url: str, monkeypatch: pytest.MonkeyPatch) -> None:
    LocalCatalogue(sqlite_url).publish("milk", FIRST)
    catalogue_db.dispose_engines()  # a new process: nothing known to be migrated
    assert catalogue_db.schema_revisions(catalogue_db.get_engine(sqlite_url)) == [catalogue_db.HEAD_REVISION]

    def no_upgrade(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("a catalogue at head was handed to Alembic")

    monkeypatch.setattr(catalogue_db, "upgrade", no_upgrade)
    assert LocalCatalogue(sqlite_url).history("milk", "G")[0].version == 1


def test_an_older_catalogue_is_migrated_when_opened(db_url: str) -> None:
    catalogue_db.upgrade(db_url, "0002")
    catalogue_db.dispose_engines()
    assert catalogue_db.schema_revisions(catalogue_db.get_engine(db_url)) == ["0002"]
    svc = LocalCatalogue(db_url)
    assert catalogue_db.schema_revisions(catalogue_db.get_engine(db_url)) == [catalogue_db.HEAD_REVISION]
    m = svc.put_medium("wine", MediumCreate(name="Red wine", conditions={"dilution": 10}))  # type: ignore[arg-type]
    assert m.conditions is not None and m.conditions.dilution == 10.0


def test_a_new_catalogue_has_no_schema_revision_until_migrated(sqlite_url: str) -> None:
    assert catalogue_db.schema_revisions(catalogue_db.get_engine(sqlite_url)) == []
    LocalCatalogue(sqlite_url)
    assert catalogue_db.schema_revisions(catalogue_db.get_engine(sqlite_url)) == [catalogue_db.HEAD_REVISION]
