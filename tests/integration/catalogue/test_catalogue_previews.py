"""Preview images: the render worker's PNG, attached with ``set_preview``, served from the object store,
shown on the page and copied into the static snapshot — both databases, a real local object store."""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np
from fastapi.testclient import TestClient
from PIL import Image

from phasecat.schemas import Channel
from phasecat.services.catalogue.api import create_app
from phasecat.services.catalogue.repository import Catalogue
from phasecat.services.catalogue.settings import CatalogueSettings
from phasecat.services.catalogue.snapshot import write_static_snapshot
from phasecat.services.stores import LocalStore, sha256_bytes
from phasecat.testing.catalogue import hg_table

PF = "/api/v1/media/milk/phase-functions"


def small_png(seed: int) -> bytes:
    rng = np.random.default_rng(seed)
    buf = io.BytesIO()
    Image.fromarray(rng.integers(0, 255, (12, 16, 3), dtype=np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def store_preview(store: LocalStore, png: bytes) -> str:
    """Stored as the render worker stores it: content-addressed under previews/."""
    sha = sha256_bytes(png)
    key = f"previews/{sha[:2]}/{sha}.png"
    store.put_bytes(key, png, sha256=sha, content_type="image/png")
    return key


def test_preview_served_from_the_store(db_url: str, tmp_path: Path) -> None:
    cat = Catalogue.from_url(db_url)
    cat.publish("milk", [hg_table(0.8, "R", n=181), hg_table(0.75, "G", n=181)])
    cat.publish("milk", [hg_table(0.82, "R", n=181)])
    store = LocalStore(tmp_path / "objects")
    png = small_png(1)
    cat.set_preview("milk", Channel.R, 1, store_preview(store, png))
    cat.set_preview("milk", Channel.R, 2, "previews/00/" + "0" * 64 + ".png")  # attached, object gone
    settings = CatalogueSettings(database_url=db_url, store_url=f"file://{tmp_path / 'objects'}")
    with TestClient(create_app(settings)) as client:  # the store is opened from the settings, on first use
        url = client.get(f"{PF}/R/versions/1").json()["preview_image_url"]
        assert url == f"{PF}/R/versions/1/preview.png"
        r = client.get(url)
        assert r.status_code == 200 and r.content == png, r.text[:200]
        assert r.headers["content-type"] == "image/png"
        assert r.headers["etag"] == f'"{sha256_bytes(png)}"'
        assert "max-age" in r.headers["cache-control"]
        again = client.get(url, headers={"If-None-Match": r.headers["etag"]})
        assert again.status_code == 304 and again.content == b"" and again.headers["etag"] == r.headers["etag"]

        assert client.get(f"{PF}/G/versions/1").json()["preview_image_url"] is None
        for path, words in (
            (f"{PF}/G/versions/1/preview.png", "no rendered preview"),
            (f"{PF}/R/versions/2/preview.png", "missing from the object store"),
            (f"{PF}/B/versions/1/preview.png", "no version 1"),
        ):
            missing = client.get(path)
            assert missing.status_code == 404, (path, missing.status_code)
            assert missing.headers["content-type"].startswith("application/problem+json")
            assert words in missing.json()["detail"], missing.json()

        page = client.get("/media/milk").text
        latest = f"{PF}/R/versions/2/preview.png"
        assert f'id="preview" class="preview-large" src="{latest}"' in page, "large: the newest 'latest' with one"
        assert page.count(f'src="{url}"') == 1 and page.count(f'src="{latest}"') == 2, "a slot per version"
        index = client.get("/").text
        assert re.findall(r'class="thumb" src="([^"]+)"', index) == [latest], "the index's thumbnail"


def test_snapshot_copies_the_previews(sqlite_url: str, tmp_path: Path) -> None:
    cat = Catalogue.from_url(sqlite_url)
    cat.publish("milk", [hg_table(0.8, "R", n=181), hg_table(0.75, "G", n=181)])
    store = LocalStore(tmp_path / "objects")
    png = small_png(2)
    key = store_preview(store, png)
    cat.set_preview("milk", Channel.R, 1, key)
    cat.set_preview("milk", Channel.G, 1, "previews/00/" + "0" * 64 + ".png")  # missing: left out
    index = write_static_snapshot(sqlite_url, tmp_path / "snap", store_url=f"file://{tmp_path / 'objects'}")
    page_path = index.parent / "media" / "milk" / "index.html"
    page = page_path.read_text(encoding="utf-8")
    srcs = set(re.findall(r'src="([^"]*preview[^"]*)"', page))
    assert srcs == {"../../media/milk/R/v1.preview.png"}, srcs
    assert (page_path.parent / next(iter(srcs))).resolve().read_bytes() == png
    assert not (page_path.parent / "G" / "v1.preview.png").exists()
    assert "no render yet" in page, "G's slot stays empty"
    thumbs = re.findall(r'class="thumb" src="([^"]+)"', index.read_text(encoding="utf-8"))
    assert thumbs == ["media/milk/R/v1.preview.png"], "G v1's preview is missing: R v1's is the thumbnail"
    assert (index.parent / thumbs[0]).read_bytes() == png
