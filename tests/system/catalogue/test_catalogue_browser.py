"""The catalogue page in headless Chromium (Debian's /usr/bin/chromium driven by Playwright; nothing downloaded).

Search finds a medium, its plot image and its rendered preview load, the download links return the
files.  ``PHASECAT_TEST_UPDATE_SCREENSHOT=1`` also writes ``docs/catalogue.png``.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import httpx
import numpy as np
import pytest

from phasecat.schemas import ChannelCoefficients
from phasecat.schemas.catalogue import MediumCreate
from phasecat.services.catalogue import exports
from phasecat.services.catalogue.api import create_app
from phasecat.services.catalogue.repository import Catalogue, MeasurementInput
from phasecat.services.catalogue.settings import CatalogueSettings
from phasecat.services.catalogue.snapshot import write_static_snapshot
from phasecat.testing.catalogue import TOKENS, LiveServer, hg_table
from tests.conftest import require

pytestmark = pytest.mark.browser

CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
SCREENSHOT = Path(__file__).resolve().parents[3] / "docs" / "catalogue.png"


def _chromium() -> str:
    path = shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None)
    require(path is not None, "chromium not found (apt-get install chromium)")
    assert path is not None
    return path


def _seed(url: str, store_dir: Path | None = None) -> None:
    cat = Catalogue.from_url(url)
    coeff = {
        c: ChannelCoefficients(sigma_t=s, sigma_s=0.97 * s)
        for c, s in (("R", 0.021), ("G", 0.026), ("B", 0.033))
    }
    cat.upsert_medium(
        "whole-milk",
        MediumCreate(
            name="Whole milk",
            description="3.5 % fat, diluted 1:400 in water",
            tags=["dairy"],
            coefficients=coeff,
        ),
    )
    cat.upsert_medium("orange-juice", MediumCreate(name="Orange juice", tags=["juice"]))
    cat.upsert_medium("red-wine", MediumCreate(name="Red wine", tags=["wine"]))
    m = MeasurementInput(campaign="winter-2026", rig_id="rig-a")
    cat.publish("whole-milk", [hg_table(0.86, "R"), hg_table(0.88, "G"), hg_table(0.9, "B")], measurement=m)
    cat.publish("whole-milk", [hg_table(0.87, "R", seed=2)], measurement=m)
    cat.publish("whole-milk", [hg_table(0.875, "R", seed=3)], status="draft", measurement=m)
    cat.publish("orange-juice", [hg_table(0.7, "R"), hg_table(0.72, "G"), hg_table(0.75, "B")])
    if store_dir is not None:  # a preview of the milk's G v1 (a gradient), as the render worker stores it
        import io

        import numpy as np
        from PIL import Image

        from phasecat.schemas import Channel
        from phasecat.services.stores import LocalStore, sha256_bytes

        ramp = np.linspace(0, 255, 48 * 64 * 3).reshape(48, 64, 3).astype(np.uint8)
        buf = io.BytesIO()
        Image.fromarray(ramp).save(buf, format="PNG")
        png = buf.getvalue()
        key = f"previews/{sha256_bytes(png)[:2]}/{sha256_bytes(png)}.png"
        LocalStore(store_dir).put_bytes(key, png, content_type="image/png")
        cat.set_preview("whole-milk", Channel.G, 1, key)


def _image_width(page: Any, selector: str) -> int:
    page.wait_for_function(
        f"document.querySelector({selector!r}) && document.querySelector({selector!r}).complete"
    )
    return int(page.evaluate(f"document.querySelector({selector!r}).naturalWidth"))


@pytest.fixture
def browser() -> Iterator[Any]:
    exe = _chromium()
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
    require(sync_playwright is not None, "the playwright package is not installed (pip install playwright)")
    assert sync_playwright is not None

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS, headless=True)
        try:
            yield b
        finally:
            b.close()


def test_page_search_plot_and_downloads(sqlite_url: str, browser: Any, tmp_path: Path) -> None:
    _seed(sqlite_url, tmp_path / "objects")
    app = create_app(
        CatalogueSettings(
            database_url=sqlite_url, api_tokens=TOKENS, store_url=f"file://{tmp_path / 'objects'}"
        )
    )
    with LiveServer(app) as srv:
        page = browser.new_page(viewport={"width": 1200, "height": 900})
        page.goto(srv.url + "/")
        assert page.locator("tr.medium-row").count() == 3
        assert page.locator("img.thumb").count() == 1 and _image_width(page, "img.thumb") == 64, (
            "index thumbnail"
        )
        page.fill("#search", "milk")
        page.click("#search-button")
        page.wait_for_url("**/?q=milk")
        rows = page.locator("tr.medium-row")
        assert rows.count() == 1 and "Whole milk" in rows.inner_text()

        page.click("a.medium-link")
        page.wait_for_url("**/media/whole-milk")
        assert page.inner_text("#medium-name") == "Whole milk"
        img = page.locator("img#plot")
        img.wait_for()
        page.wait_for_function("document.getElementById('plot').complete")
        width = page.evaluate("document.getElementById('plot').naturalWidth")
        assert width > 400, f"plot image did not load (naturalWidth {width})"
        page.evaluate("window.scrollTo(0, 0)")
        shot = tmp_path / "catalogue.png"
        page.screenshot(path=str(shot), full_page=False)
        assert shot.stat().st_size > 30_000
        if os.environ.get("PHASECAT_TEST_UPDATE_SCREENSHOT") == "1":
            shutil.copyfile(shot, SCREENSHOT)
        assert page.locator("#channel-R tr[id^=v-R-]").count() == 3
        assert page.locator(".preview").count() == 5, "a preview slot per version"
        assert _image_width(page, "img#preview") == 64, "the large preview did not load"
        assert _image_width(page, "#v-G-1 .preview img") == 64, "the preview in G v1's slot did not load"
        assert page.locator(".preview img").count() == 1, "the other versions have no preview"

        links = page.locator("a.download")
        hrefs = [links.nth(i).get_attribute("href") for i in range(links.count())]
        assert len(hrefs) == 5 * 5
        with httpx.Client(base_url=srv.url) as http:
            for href in hrefs:
                r = http.get(str(href))
                assert r.status_code == 200 and "attachment" in r.headers["content-disposition"], href
                if "format=mitsuba" in str(href):
                    n = len(exports.read_mitsuba(r.content))
                    assert n >= 1025 and f"grid of {n} points".encode() in r.content, (
                        "the header states the grid"
                    )
        # A real browser download through the page, too.
        with page.expect_download() as info:
            page.click("#v-G-1 a.download[data-format=csv]")
        saved = tmp_path / info.value.suggested_filename
        info.value.save_as(saved)
        assert (
            saved.name == "whole-milk_G_v1.csv" and exports.read_csv(saved.read_bytes())["values"].size == 721
        )

        page.close()


def test_static_snapshot_search_works_offline(sqlite_url: str, browser: Any, tmp_path: Path) -> None:
    _seed(sqlite_url, tmp_path / "objects")
    index = write_static_snapshot(sqlite_url, tmp_path / "snap", store_url=f"file://{tmp_path / 'objects'}")
    page = browser.new_page()
    page.goto(index.as_uri())
    page.fill("#search", "juice")
    page.click("#search-button")
    visible = page.locator("tr.medium-row:not([hidden])")
    assert visible.count() == 1 and "Orange juice" in visible.inner_text()
    page.click("tr.medium-row:not([hidden]) a.medium-link")
    page.wait_for_function("document.getElementById('plot') && document.getElementById('plot').complete")
    assert page.evaluate("document.getElementById('plot').naturalWidth") > 400
    page.goto((index.parent / "media" / "whole-milk" / "index.html").as_uri())
    assert _image_width(page, "img#preview") == 64, "the snapshot's copy of the preview did not load"
    page.close()


def test_page_overlays_two_versions_and_shows_method_and_flags(
    sqlite_url: str, browser: Any, tmp_path: Path
) -> None:
    _seed(sqlite_url)
    flag = {"code": "low_snr", "channel": "R", "severity": "warning", "message": "few photons past 40°"}
    Catalogue.from_url(sqlite_url).publish(
        "whole-milk",
        [hg_table(0.6, "R", seed=9)],
        measurement=MeasurementInput(method="ms_corrected", quality_flags=[flag]),
    )
    app = create_app(CatalogueSettings(database_url=sqlite_url, api_tokens=TOKENS))
    with LiveServer(app) as srv:
        page = browser.new_page(viewport={"width": 1200, "height": 1400})
        page.goto(srv.url + "/media/whole-milk")
        row = page.locator("#v-R-4")
        assert row.locator("td.method").inner_text() == "ms_corrected"
        assert row.locator(".flag-warning").inner_text() == "warning: low_snr [R]"
        assert page.locator("#v-R-1 td.flags").inner_text() == "none"
        overlay = page.locator("#overlay-R")
        overlay.scroll_into_view_if_needed()
        assert overlay.locator("polyline.curve").count() == 2, "two versions drawn"
        legends = overlay.locator("text.legend").all_text_contents()
        assert legends[0].startswith("v3 · draft") and legends[1].startswith("v4 · published · ms_corrected")
        assert "warning: low_snr" in legends[1]
        before = overlay.locator("polyline.curve").nth(0).get_attribute("points")
        page.select_option("#channel-R .overlay-a", "1")
        assert overlay.locator("polyline.curve").nth(0).get_attribute("points") != before, (
            "the choice redraws"
        )
        assert str(overlay.locator("text.legend").nth(0).text_content()).startswith("v1 ·")
        shot = tmp_path / "overlay.png"
        page.locator("#channel-R").screenshot(path=str(shot))
        assert shot.stat().st_size > 10_000
        # the curves differ (HG 0.86 against 0.6): the screenshot holds both colours
        from PIL import Image

        pixels = {tuple(p) for p in np.asarray(Image.open(shot).convert("RGB")).reshape(-1, 3).tolist()}
        assert (31, 119, 180) in pixels and (214, 39, 40) in pixels, "both overlay colours are visible"
        page.close()


def test_static_snapshot_honours_q_in_the_address(sqlite_url: str, browser: Any, tmp_path: Path) -> None:
    _seed(sqlite_url)
    index = write_static_snapshot(sqlite_url, tmp_path / "snap")
    page = browser.new_page()
    page.goto(index.as_uri() + "?q=wine")
    visible = page.locator("tr.medium-row:not([hidden])")
    assert visible.count() == 1 and "Red wine" in visible.inner_text()
    assert page.input_value("#search") == "wine" and "matching" in page.inner_text("#count")
    page.goto((index.parent / "media" / "whole-milk" / "index.html").as_uri())
    assert page.locator("#overlay-R polyline.curve").count() == 2, "the snapshot overlays versions offline"
    page.close()


def test_docs_render_the_openapi_31_operations_from_this_server_only(sqlite_url: str, browser: Any) -> None:
    """``/docs`` (Swagger UI 5, vendored) renders the app's OpenAPI 3.1 under the page's strict CSP:
    the operations are listed, "Try it out" runs one against the server, every request the page made
    went to the server itself, and nothing was refused by the CSP (Chromium reports a refusal as a
    console error) or thrown."""
    _seed(sqlite_url)
    app = create_app(CatalogueSettings(database_url=sqlite_url, api_tokens=TOKENS))
    with LiveServer(app) as srv:
        page = browser.new_page(viewport={"width": 1200, "height": 1400})
        requested: list[str] = []
        problems: list[str] = []
        page.on("request", lambda request: requested.append(request.url))
        page.on("pageerror", lambda error: problems.append(f"page error: {error}"))
        page.on(
            "console",
            lambda msg: problems.append(f"console {msg.type}: {msg.text}") if msg.type == "error" else None,
        )
        answer = page.goto(srv.url + "/docs")
        assert answer is not None and "'unsafe" not in answer.headers["content-security-policy"]
        path = page.locator('.opblock-summary-path[data-path="/api/v1/media"]')
        block = page.locator(".opblock.opblock-get", has=path)
        block.wait_for(timeout=20_000)
        assert page.locator(".opblock").count() >= 10, "every operation is listed"
        assert page.locator(".opblock-post").count() >= 1 and page.locator(".opblock-put").count() >= 1
        assert "Phasecat catalogue" in page.inner_text(".info .title")
        assert "OAS 3.1" in page.inner_text(".info"), "the OpenAPI version badge"
        assert "Unable to render" not in page.content()

        # "Try it out" on GET /api/v1/media: the fetch is allowed by the CSP (connect-src 'self').
        block.locator(".opblock-summary").click()
        block.locator("button.try-out__btn").click()
        block.locator("button.execute").click()
        status = block.locator(".live-responses-table tbody .response-col_status").first
        status.wait_for(timeout=20_000)
        assert status.inner_text().strip().startswith("200")
        assert "whole-milk" in block.locator(".live-responses-table .microlight").first.inner_text()

        own = urlsplit(srv.url).netloc
        foreign = [u for u in requested if urlsplit(u).scheme not in ("data", "blob") and urlsplit(u).netloc != own]
        assert not foreign, f"the docs page asked another server: {foreign}"
        paths = {urlsplit(u).path for u in requested}
        assert {"/docs", "/openapi.json", "/docs-static/swagger-ui/swagger-ui-bundle.js", "/api/v1/media"} <= paths
        assert not problems, problems
        page.close()
