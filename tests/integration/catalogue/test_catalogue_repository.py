"""Storage rules of the catalogue, on SQLite and on a real PostgreSQL server."""

from __future__ import annotations

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import Column, Integer, MetaData, String, Table, inspect

from phasecat.schemas import Channel
from phasecat.schemas.catalogue import MediumCreate, VersionStatus
from phasecat.services.catalogue import db as catalogue_db
from phasecat.services.catalogue.db import include_object
from phasecat.services.catalogue.http.etags import version_etag
from phasecat.services.catalogue.models import Base
from phasecat.services.catalogue.repository import (
    Catalogue,
    CatalogueError,
    Conflict,
    MeasurementInput,
    NotFound,
    PreconditionFailed,
    PreconditionRequired,
    alias_etag,
    content_hash,
)
from phasecat.testing.catalogue import hg_table

CATALOGUE_TABLES = {
    "catalogue_media",
    "catalogue_medium_tags",
    "catalogue_measurements",
    "catalogue_phase_versions",
    "catalogue_aliases",
    "catalogue_revision",
    "catalogue_alembic_version",
}


def test_migrations_from_empty_match_the_models_and_ignore_pipeline_tables(db_url: str) -> None:
    engine = catalogue_db.get_engine(db_url)
    # A job-tracker table already in the database must survive and be ignored.
    jobs = MetaData()
    Table("pipeline_jobs", jobs, Column("id", Integer, primary_key=True), Column("state", String(20)))
    jobs.create_all(engine)
    assert set(inspect(engine).get_table_names()) == {"pipeline_jobs"}

    catalogue_db.upgrade(db_url)
    assert set(inspect(engine).get_table_names()) == CATALOGUE_TABLES | {"pipeline_jobs"}
    with engine.connect() as conn:
        ctx = MigrationContext.configure(
            conn, opts={"include_object": include_object, "compare_type": True, "version_table": catalogue_db.VERSION_TABLE}
        )
        diff = compare_metadata(ctx, Base.metadata)
    assert diff == [], f"migrations and models disagree: {diff}"

    # Down to empty and back up: the pipeline table is never touched.
    from alembic import command

    command.downgrade(catalogue_db.alembic_config(db_url), "base")
    assert set(inspect(engine).get_table_names()) == {"pipeline_jobs", "catalogue_alembic_version"}
    catalogue_db.upgrade(db_url)
    assert CATALOGUE_TABLES <= set(inspect(engine).get_table_names())


def test_versions_are_numbered_per_channel_and_republishing_creates_nothing(db_url: str) -> None:
    cat = Catalogue.from_url(db_url)
    first = cat.publish("milk", [hg_table(0.8, "R"), hg_table(0.7, "G")], medium_name="Whole milk")
    assert [(v.channel, v.version, v.created) for v in first] == [(Channel.R, 1, True), (Channel.G, 1, True)]
    again = cat.publish("milk", [hg_table(0.8, "R"), hg_table(0.7, "G")])
    assert [(v.version, v.created) for v in again] == [(1, False), (1, False)]
    assert [v.content_sha256 for v in again] == [v.content_sha256 for v in first]
    second = cat.publish("milk", [hg_table(0.81, "R")])
    assert (second[0].version, second[0].created) == (2, True)
    assert cat.stats() == {"media": 1, "versions": 3}

    v2 = cat.get_version("milk", Channel.R, "latest")
    assert (v2.version, v2.parent_version, v2.aliases) == (2, 1, ["latest"])
    assert cat.get_version("milk", Channel.R, 1).table.g == 0.8
    assert cat.get_medium("milk").name == "Whole milk"
    hist = cat.list_versions("milk", Channel.R)
    assert [v.version for v in hist.items] == [2, 1]


def test_stored_table_is_the_published_one(db_url: str) -> None:
    cat = Catalogue.from_url(db_url)
    table = hg_table(0.9, "B", seed=3)
    (pv,) = cat.publish("juice", [table])
    got = cat.get_version("juice", Channel.B, pv.version)
    assert got.table.theta == table.theta and got.table.values == table.values
    assert got.table.sigma == table.sigma and got.table.measured == table.measured
    assert got.table.fits == table.fits
    assert got.content_sha256 == content_hash(table) == pv.content_sha256
    lo, hi = got.theta_measured or (0.0, 0.0)
    assert 0.0349 < lo < 0.04 and 0.86 < hi < 0.873, (lo, hi)


def test_four_pi_tables_are_stored_on_the_unit_sphere(db_url: str) -> None:
    cat = Catalogue.from_url(db_url)
    t = hg_table(0.5)
    four_pi = t.model_copy(update={"values": [v * 4 * 3.141592653589793 for v in t.values], "normalization": "four_pi", "sigma": None})
    cat.publish("wine", [four_pi])
    got = cat.get_version("wine", Channel.R)
    assert got.table.normalization.value == "unit_sphere"
    assert max(abs(a / b - 1) for a, b in zip(got.table.values, t.values, strict=True)) < 1e-12


def test_drafts_publish_retract_and_latest_follows(db_url: str) -> None:
    cat = Catalogue.from_url(db_url)
    cat.publish("milk", [hg_table(0.8)])
    (d,) = cat.publish("milk", [hg_table(0.85)], status="draft")
    assert (d.version, d.status) == (2, VersionStatus.DRAFT)
    assert cat.get_version("milk", Channel.R, "latest").version == 1, "a draft must not move latest"
    assert cat.get_version("milk", Channel.R, 2).status == VersionStatus.DRAFT

    # Publishing the same content as published promotes the draft instead of adding a version.
    (p,) = cat.publish("milk", [hg_table(0.85)], status="published")
    assert (p.version, p.created, p.status) == (2, False, VersionStatus.PUBLISHED)
    assert cat.get_version("milk", Channel.R, "latest").version == 2
    with pytest.raises(Conflict, match="only a draft can be published"):
        cat.publish_draft("milk", Channel.R, 2)

    retracted = cat.retract("milk", Channel.R, 2, reason="beam centre was off")
    assert retracted.status == VersionStatus.RETRACTED and retracted.retracted_reason == "beam centre was off"
    assert cat.get_version("milk", Channel.R, "latest").version == 1, "latest must step back from a retracted version"
    assert cat.get_version("milk", Channel.R, 2).table.g == 0.85, "a retracted version stays readable"
    with pytest.raises(Conflict, match="already retracted"):
        cat.retract("milk", Channel.R, 2, reason="again")
    cat.retract("milk", Channel.R, 1, reason="all wrong")
    with pytest.raises(NotFound, match="no alias 'latest'"):
        cat.get_version("milk", Channel.R, "latest")


def test_alias_moves_need_the_current_etag(db_url: str) -> None:
    cat = Catalogue.from_url(db_url)
    cat.publish("milk", [hg_table(0.8)])
    cat.publish("milk", [hg_table(0.82)])
    created = cat.move_alias("milk", Channel.R, "recommended", 1, if_match=None)
    assert (created.version, created.revision) == (1, 1)
    with pytest.raises(PreconditionRequired):
        cat.move_alias("milk", Channel.R, "recommended", 2, if_match=None)
    with pytest.raises(PreconditionFailed):
        cat.move_alias("milk", Channel.R, "recommended", 2, if_match=alias_etag(7))
    moved = cat.move_alias("milk", Channel.R, "recommended", 2, if_match=alias_etag(1))
    assert (moved.version, moved.revision) == (2, 2)
    with pytest.raises(PreconditionFailed):  # the old ETag is stale now
        cat.move_alias("milk", Channel.R, "recommended", 1, if_match=alias_etag(1))
    assert cat.get_version("milk", Channel.R, "recommended").version == 2
    (d,) = cat.publish("milk", [hg_table(0.83)], status="draft")
    with pytest.raises(Conflict, match="published version"):
        cat.move_alias("milk", Channel.R, "recommended", d.version, if_match="*")
    with pytest.raises(NotFound):
        cat.move_alias("milk", Channel.R, "recommended", 99, if_match="*")


def test_search_by_name_tag_campaign_and_rig_with_cursor_pages(db_url: str) -> None:
    cat = Catalogue.from_url(db_url)
    cat.upsert_medium("whole-milk", MediumCreate(name="Whole milk", tags=["dairy", "opaque"], description="3.5 % fat"))
    cat.upsert_medium("skim-milk", MediumCreate(name="Skim milk", tags=["dairy"]))
    cat.upsert_medium("red-wine", MediumCreate(name="Red wine", tags=["wine"]))
    for i in range(7):
        cat.upsert_medium(f"dilution-{i}", MediumCreate(name=f"Dilution {i}"))
    cat.publish("red-wine", [hg_table(0.6)], measurement=MeasurementInput(campaign="autumn-2026", rig_id="rig-b"))

    assert [m.slug for m in cat.list_media(q="MILK").items] == ["skim-milk", "whole-milk"]
    assert [m.slug for m in cat.list_media(q="fat").items] == ["whole-milk"]
    assert [m.slug for m in cat.list_media(tag="dairy").items] == ["skim-milk", "whole-milk"]
    assert [m.slug for m in cat.list_media(q="opaq").items] == ["whole-milk"]
    assert [m.slug for m in cat.list_media(campaign="autumn-2026").items] == ["red-wine"]
    assert [m.slug for m in cat.list_media(rig="rig-b").items] == ["red-wine"]
    assert cat.list_media(q="nothing-like-this").items == []
    wine = cat.get_medium("red-wine")
    assert wine.campaigns == ["autumn-2026"] and wine.rigs == ["rig-b"]

    seen, cursor, pages = [], None, 0
    while True:
        page = cat.list_media(limit=3, cursor=cursor)
        seen += [m.slug for m in page.items]
        pages += 1
        cursor = page.next_cursor
        if cursor is None:
            break
    assert pages == 4 and seen == sorted(seen) and len(seen) == len(set(seen)) == 10
    with pytest.raises(CatalogueError, match="cursor"):
        cat.list_media(cursor="not-a-cursor")


def test_upsert_replaces_descriptive_fields(db_url: str) -> None:
    cat = Catalogue.from_url(db_url)
    m, created = cat.upsert_medium("milk", MediumCreate(name="Milk", tags=["a", "b"]))
    assert created and m.tags == ["a", "b"]
    m, created = cat.upsert_medium(
        "milk", MediumCreate(name="Milk 2", tags=["b", "c"], coefficients={"R": {"sigma_t": 0.2, "sigma_s": 0.19}})
    )
    assert not created and m.name == "Milk 2" and m.tags == ["b", "c"]
    assert m.coefficients[Channel.R].sigma_s == 0.19


def test_diff_reports_per_angle_difference_with_uncertainty(db_url: str) -> None:
    cat = Catalogue.from_url(db_url)
    cat.publish("milk", [hg_table(0.80)])
    cat.publish("milk", [hg_table(0.80, seed=1)])  # same curve, 1e-6 noise
    cat.publish("milk", [hg_table(0.70)])
    same = cat.diff("milk", Channel.R, 1, 2)
    assert same.rms_relative_difference < 1e-5 and same.max_abs_z is not None and same.max_abs_z < 1e-3
    d = cat.diff("milk", Channel.R, 1, "latest")
    assert (d.from_version, d.to_version) == (1, 3)
    assert d.max_abs_z is not None and d.max_abs_z > 3, "g 0.8 vs 0.7 must differ by many σ (σ = 5 %)"
    assert len(d.theta) == len(d.difference) == len(d.measured_both)
    assert any(d.measured_both) and not all(d.measured_both)


def test_slugs_and_refs_are_checked(db_url: str) -> None:
    cat = Catalogue.from_url(db_url)
    for bad in ["../etc", "a/b", "Milk", ""]:
        with pytest.raises(CatalogueError, match="slug"):
            cat.publish(bad, [hg_table(0.5)])
    cat.publish("milk", [hg_table(0.5)])
    with pytest.raises(CatalogueError, match="neither a number nor an alias"):
        cat.get_version("milk", Channel.R, "../1")
    with pytest.raises(NotFound):
        cat.get_version("milk", Channel.G, "latest")
    with pytest.raises(CatalogueError, match="one table per channel"):
        cat.publish("milk", [hg_table(0.5), hg_table(0.6)])


def test_version_numbers_beyond_the_column_range_are_refused(db_url: str) -> None:
    cat = Catalogue.from_url(db_url)
    cat.publish("milk", [hg_table(0.5)])
    with pytest.raises(CatalogueError, match="version must lie in"):
        cat.get_version("milk", Channel.R, "3000000000")
    with pytest.raises(CatalogueError, match="version must lie in"):
        cat.get_version("milk", Channel.R, 0)


def test_preview_slot_changes_the_etag_not_the_content(db_url: str) -> None:
    cat = Catalogue.from_url(db_url)
    (pv,) = cat.publish("milk", [hg_table(0.5)])
    before = version_etag(cat.version_state("milk", Channel.R, 1), "json")
    cat.set_preview("milk", Channel.R, 1, "previews/milk-R-v1.png")
    got = cat.get_version("milk", Channel.R, 1)
    etag = version_etag(cat.version_state("milk", Channel.R, 1), "json")
    assert got.preview_image_url == "/api/v1/media/milk/phase-functions/R/versions/1/preview.png"
    assert got.content_sha256 == pv.content_sha256 and cat.get_preview_key("milk", Channel.R, 1) == "previews/milk-R-v1.png"
    assert etag != before and etag == version_etag(cat.version_state("milk", Channel.R, "latest"), "json")
