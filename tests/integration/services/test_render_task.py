"""Render worker: catalogue → Mitsuba → object store → catalogue preview slot, directly and through Celery."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import select

from phasecat.pipelines.phase import HenyeyGreenstein, phase_grid
from phasecat.schemas import (
    Channel,
    ChannelCoefficients,
    MediumCreate,
    PhaseFunctionTable,
    RenderRequest,
    RenderResult,
)
from phasecat.services.catalogue.models import PhaseVersionRow
from phasecat.services.catalogue.repository import Catalogue
from phasecat.services.keys import preview_key, result_object_key
from phasecat.services.stores import LocalStore, open_store, sha256_bytes
from phasecat.services.usecases.errors import PermanentError
from phasecat.services.usecases.render import run_render
from phasecat.testing.servers import settings_for, wait_for, worker, worker_ready

SMALL = {"width": 16, "height": 16, "samples": 4, "scene": "sphere"}


def hg_table(channel: str, g: float, *, n: int = 401) -> PhaseFunctionTable:
    theta = phase_grid(g, n)
    hg = HenyeyGreenstein(g)
    # measured between 2° and 40°, the rest is the fitted model: rendered as stored
    measured = [bool(0.035 < t < 0.7) for t in theta]
    return PhaseFunctionTable(channel=Channel(channel), theta=theta.tolist(), values=hg.pdf(theta).tolist(),
                              measured=measured, g=g)


def make_catalogue(url: str, *, channels: str = "RGB", coefficients: bool = True, status: str = "published") -> Catalogue:
    cat = Catalogue.from_url(url)
    coeffs = {Channel(c): ChannelCoefficients(sigma_t=0.05 + 0.01 * i, sigma_s=0.04) for i, c in enumerate("RGB")}
    cat.upsert_medium("test-milk", MediumCreate(name="Test milk", coefficients=coeffs if coefficients else {}))
    g = {"R": 0.8, "G": 0.85, "B": 0.9}
    cat.publish("test-milk", [hg_table(c, g[c]) for c in channels], status=status)
    return cat


def preview_keys(cat: Catalogue) -> dict[str, str | None]:
    with cat.sessions() as s:
        return {r.channel: r.preview_image_key for r in s.scalars(select(PhaseVersionRow))}


def test_render_is_stored_attached_and_idempotent(tmp_path: Path) -> None:
    cat = make_catalogue(f"sqlite:///{tmp_path}/cat.sqlite")
    store = LocalStore(tmp_path / "objects")
    req = RenderRequest(medium="test-milk", **SMALL)
    res = run_render(req, store=store, catalogue=cat)
    png = store.get_bytes(res.image_key)
    assert res.image_key == preview_key(sha256_bytes(png)) and res.image_sha256 == sha256_bytes(png)
    from PIL import Image

    assert Image.open(io.BytesIO(png)).size == (16, 16)
    assert res.versions == {Channel.R: 1, Channel.G: 1, Channel.B: 1} and res.attached == res.versions
    assert sorted(map(sorted, res.channel_groups)) == [["B"], ["G"], ["R"]], "three phase functions, three renders"
    assert res.coefficients[Channel.B].sigma_t == pytest.approx(0.07)
    assert preview_keys(cat) == {"R": res.image_key, "G": res.image_key, "B": res.image_key}
    stored = RenderResult.model_validate_json(store.get_bytes(result_object_key("render", res.result_key)))
    assert stored.image_key == res.image_key
    keys = sorted(store.list_keys(""))
    again = run_render(req, store=store, catalogue=cat)
    assert again.image_key == res.image_key and again.result_key == res.result_key
    assert sorted(store.list_keys("")) == keys, "a repeated request writes nothing new"
    other = run_render(req.model_copy(update={"seed": 1}), store=store, catalogue=cat)
    assert other.result_key != res.result_key and other.image_key != res.image_key


def test_missing_coefficients_refused_and_request_coefficients_used(tmp_path: Path) -> None:
    cat = make_catalogue(f"sqlite:///{tmp_path}/cat.sqlite", coefficients=False)
    store = LocalStore(tmp_path / "objects")
    with pytest.raises(PermanentError, match="no σt, σs for channels R, G, B"):
        run_render(RenderRequest(medium="test-milk", **SMALL), store=store, catalogue=cat)
    coeffs = {c: ChannelCoefficients(sigma_t=0.1, sigma_s=0.0) for c in Channel}
    res = run_render(RenderRequest(medium="test-milk", coefficients=coeffs, **SMALL), store=store, catalogue=cat)
    assert res.channel_groups == [[Channel.R, Channel.G, Channel.B]], "nothing scatters: one render"
    with pytest.raises(PermanentError, match="medium 'no-such'"):
        run_render(RenderRequest(medium="no-such", **SMALL), store=store, catalogue=cat)
    with pytest.raises(PermanentError, match="version 7"):
        run_render(RenderRequest(medium="test-milk", versions={Channel.R: 7}, **SMALL), store=store, catalogue=cat)


def test_drafts_are_previewed_when_nothing_is_published(tmp_path: Path) -> None:
    cat = make_catalogue(f"sqlite:///{tmp_path}/cat.sqlite", status="draft")
    res = run_render(RenderRequest(medium="test-milk", **SMALL), store=LocalStore(tmp_path / "objects"), catalogue=cat)
    assert res.versions == {Channel.R: 1, Channel.G: 1, Channel.B: 1} and res.attached == res.versions
    assert any("no published version: rendered draft v1" in n for n in res.notes), res.notes


def test_missing_channel_borrows_the_nearest_table(tmp_path: Path) -> None:
    cat = make_catalogue(f"sqlite:///{tmp_path}/cat.sqlite", channels="RG")
    same = ChannelCoefficients(sigma_t=0.06, sigma_s=0.04)
    coeffs = {Channel.R: ChannelCoefficients(sigma_t=0.05, sigma_s=0.04), Channel.G: same, Channel.B: same}
    res = run_render(RenderRequest(medium="test-milk", attach_preview=False, coefficients=coeffs, **SMALL),
                     store=LocalStore(tmp_path / "objects"), catalogue=cat)
    assert any("channel B has no version" in n and "G's table" in n for n in res.notes), res.notes
    assert res.versions == {Channel.R: 1, Channel.G: 1}
    assert sorted(sorted(g) for g in res.channel_groups) == [["B", "G"], ["R"]], "B is G's twin: one render"
    assert res.attached == {} and set(preview_keys(cat).values()) == {None}


@pytest.mark.integration
@pytest.mark.parametrize("mode", ["embedded_env", "distributed_env"])
def test_render_task_through_a_celery_worker(tmp_path: Path, mode: str, request: pytest.FixtureRequest) -> None:
    """A real ``phasecat worker --queues render`` process (prefork) renders, stores and attaches.

    Embedded: SQLite broker, local object store. Distributed: Redis broker, versitygw S3 store.
    """
    from phasecat.services.worker.app import client_app

    env: dict[str, str] = request.getfixturevalue(mode)
    s = settings_for(env)
    s.ensure_dirs()
    cat = make_catalogue(s.database.url)
    w = worker(env, tmp_path / "worker.log", queues="render", concurrency=1)
    try:
        wait_for(lambda: worker_ready(w), timeout=90, what="render worker ready")
        app = client_app(s)
        req = RenderRequest(medium="test-milk", **SMALL)
        out = app.send_task("phasecat.render", args=[req.model_dump(mode="json")], queue="render").get(timeout=120)
        res = RenderResult.model_validate(out)
        assert res.samples == 4 and "mitsuba" in res.renderer
        store = open_store(s.store.url)
        assert sha256_bytes(store.get_bytes(res.image_key)) == res.image_sha256
        assert preview_keys(cat) == {"R": res.image_key, "G": res.image_key, "B": res.image_key}
        # the same request again (a redelivery, a second click): the stored result, nothing rendered or written
        twice = app.send_task("phasecat.render", args=[req.model_dump(mode="json")], queue="render").get(timeout=120)
        assert RenderResult.model_validate(twice).result_key == res.result_key
        assert len(list(store.list_keys("previews/"))) == 1 and len(list(store.list_keys("results/render/"))) == 1
        # invalid input fails at once, with a readable reason (no retries)
        bad = req.model_copy(update={"scene": "cathedral"}).model_dump(mode="json")
        with pytest.raises(Exception, match="scene"):
            app.send_task("phasecat.render", args=[bad], queue="render").get(timeout=60)
        assert np.isfinite(res.rel_noise)
    finally:
        w.stop()


def test_cli_renders_a_catalogued_medium(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from phasecat.services.cli import main
    from phasecat.services.config import get_settings

    url = f"sqlite:///{tmp_path}/cat.sqlite"
    make_catalogue(url)
    monkeypatch.setenv("PHASECAT_DATABASE_URL", url)
    monkeypatch.setenv("PHASECAT_DATA_DIR", str(tmp_path / "data"))
    get_settings.cache_clear()
    out = tmp_path / "milk.png"
    try:
        rc = main(["render", "--medium", "test-milk", "--version", "1", "--size", "16x16", "--samples", "2", "--json",
                   "--out", str(out)])
        summary = json.loads(capsys.readouterr().out)
        missing = main(["render", "--medium", "test-milk", "--version", "5", "--size", "16x16", "--out", str(out)])
        err = capsys.readouterr().err
    finally:
        get_settings.cache_clear()
    assert rc == 0 and out.stat().st_size > 0
    assert summary["versions"] == {"R": 1, "G": 1, "B": 1}
    assert missing == 2 and "version 5" in err, err
