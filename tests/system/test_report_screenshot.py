"""``python -m phasecat.testing.screenshot``: a campaign report's plots of one channel in headless Chromium
(the documentation's ``docs/campaign-report.png`` is made this way from ``make demo``'s report)."""

from __future__ import annotations

from pathlib import Path

import pytest
from PIL import Image

from phasecat.pipelines.campaign_report import write_report
from phasecat.schemas import Channel
from phasecat.schemas.campaign import CampaignReport
from phasecat.testing.screenshot import chromium_path, main
from tests.conftest import require
from tests.unit.test_campaign_report_plots import medium

pytestmark = pytest.mark.browser


def test_screenshot_of_one_channels_plots(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    require(chromium_path() is not None, "chromium not found (apt-get install chromium)")
    index, _ = write_report(CampaignReport(campaign="c", channels=[Channel.G], chi2_threshold=2.0,
                                           media=[medium()]), tmp_path / "report")
    out = tmp_path / "shot.png"
    assert main([str(index), str(out), "--selector", "#plots-milk-G"]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    with Image.open(out) as img:
        width, height = img.size
        colours = len(img.convert("RGB").getcolors(maxcolors=1 << 20) or [])
    assert 1000 < width <= 1320 and height > 600, (width, height)  # both figures, one above the other
    assert colours > 200, "the plots did not render"
    assert main([str(index), str(out), "--selector", "#plots-no-such-medium"]) == 2
    assert "matches the selector" in capsys.readouterr().err
    assert main([str(tmp_path / "missing.html"), str(out)]) == 2
    assert "make demo" in capsys.readouterr().err
