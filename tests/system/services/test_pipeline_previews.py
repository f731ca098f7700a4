"""Previews end to end: an extraction in embedded mode is published, the extract worker queues a render,
the render worker attaches its PNG to the published versions, and the catalogue API serves it."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from PIL import Image

from phasecat.schemas import Channel, ChannelCoefficients, ExtractionOptions, RenderRequest
from phasecat.services.catalogue.api import create_app
from phasecat.services.catalogue.repository import Catalogue
from phasecat.services.catalogue.settings import CatalogueSettings
from phasecat.services.config import PhasecatSettings
from phasecat.services.embedded import run_embedded_campaign
from phasecat.services.keys import render_task_id
from phasecat.services.stores import open_store, sha256_bytes
from phasecat.services.worker.app import client_app, queue_lengths
from phasecat.services.worker.extract import render_enqueuer
from phasecat.testing.frames import FrameFactory

pytestmark = [pytest.mark.integration]

SMALL = {"width": 16, "height": 16, "samples": 4, "scene": "sphere"}


def test_embedded_extraction_ends_with_a_served_preview(tmp_path: Path, frame_factory: FrameFactory) -> None:
    frame_factory.write_set(tmp_path / "frames", "p0", seed=90)
    data = tmp_path / "data"
    coefficients = {c: ChannelCoefficients(sigma_t=0.02, sigma_s=0.018) for c in Channel}
    run = run_embedded_campaign(
        tmp_path / "frames", rig_id="rig-1", campaign="previews", medium="test-milk",
        calibration=frame_factory.calibration(), coefficients=coefficients,
        options=ExtractionOptions(method="exact"), data_dir=data, publish="draft", timeout_s=180,
        render_previews=True, render_options=SMALL,
    )
    (outcome,) = run.sets
    assert outcome.state == "done", outcome.reason
    assert outcome.preview is not None, f"no preview: {outcome.preview_error} (worker log {run.worker_log})"
    preview = outcome.preview
    store = open_store(f"file://{data / 'objects'}")
    png = store.get_bytes(preview.image_key)
    assert sha256_bytes(png) == preview.image_sha256
    assert Image.open(io.BytesIO(png)).size == (16, 16) and preview.samples == 4, "the run's render options"
    assert preview.coefficients[Channel.G].sigma_t == pytest.approx(0.02), "the campaign's σt reached the render"
    assert list(store.list_keys("previews/")) == [preview.image_key], "one preview for one extraction"

    url = f"sqlite:///{data / 'catalogue.sqlite'}"
    cat = Catalogue.from_url(url)
    published = {ch: cat.list_versions("test-milk", ch).items[0] for ch in Channel}
    assert preview.attached == {ch: v.version for ch, v in published.items()}, "attached to the published versions"
    with TestClient(create_app(CatalogueSettings(database_url=url, store_url=f"file://{data / 'objects'}"))) as c:
        for ch, summary in published.items():
            got = c.get(f"/api/v1/media/test-milk/phase-functions/{ch.value}/versions/{summary.version}").json()
            assert got["status"] == "draft" and got["preview_image_url"], got
            r = c.get(got["preview_image_url"])
            assert r.status_code == 200 and r.content == png and r.headers["etag"] == f'"{preview.image_sha256}"'

    # a repeated extraction does not queue the finished render again; another one is queued
    settings = PhasecatSettings(data_dir=data, database_url=url, broker_url=f"sqla+sqlite:///{data}/broker.sqlite",
                                result_backend=f"db+sqlite:///{data}/results.sqlite")
    app = client_app(settings)
    send = render_enqueuer(app)
    request = RenderRequest(medium="test-milk", versions=preview.attached, **SMALL)
    assert outcome.result is not None and outcome.result.result_key is not None
    send(request, render_task_id(outcome.result.result_key))
    assert queue_lengths(app, ("render",)) == {"render": 0}, "already rendered: nothing queued"
    send(request, "render-another-extraction")
    assert queue_lengths(app, ("render",)) == {"render": 1}
