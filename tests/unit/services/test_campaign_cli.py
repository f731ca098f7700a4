"""``phasecat campaign validate`` and ``phasecat reextract --dry-run`` from the command line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from phasecat.services.cli import main
from tests.support.campaign_data import write_campaign


def test_validate_accepts_and_refuses_naming_the_field(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_campaign(tmp_path)
    assert main(["campaign", "validate", str(path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["rigs"] == ["rig-a", "rig-b", "rig-c"] and [c["frames"] for c in summary["captures"]] == [2, 2, 2]
    bad = path.read_text(encoding="utf-8").replace("sigma_s: [0.018]", "sigma_s: [0.041]").replace(
        "rig: rig-b,", "rig: rig-z,")
    path.write_text(bad, encoding="utf-8")
    assert main(["campaign", "validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert "media[0].coefficients: sigma_s[0] = 0.041" in err, err


def test_reextract_dry_run_on_an_empty_archive(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    from phasecat.services import config

    monkeypatch.setenv("PHASECAT_DATA_DIR", str(tmp_path / "data"))
    for name in ("PHASECAT_BROKER_URL", "PHASECAT_RESULT_BACKEND", "PHASECAT_STORE_URL", "PHASECAT_DATABASE_URL"):
        monkeypatch.delenv(name, raising=False)
    config.get_settings.cache_clear()
    try:
        assert main(["reextract", "--all", "--method", "paper", "--dry-run", "--json"]) == 0
    finally:
        config.get_settings.cache_clear()
    out = json.loads(capsys.readouterr().out)
    assert {k: out[k] for k in ("items", "submitted", "skipped", "failed")} == {"items": 0, "submitted": 0,
                                                                                "skipped": 0, "failed": 0}
