"""The example files a lab copies (docs/examples/): the campaign manifest loads with the manifest loader
(next to the example rig and frames, as docs/rig-guide.md lays them out), and the example rig file is a
complete calibration."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml

from phasecat.schemas import RigCalibration
from phasecat.schemas.campaign import CampaignManifest, ManifestError

EXAMPLES = Path(__file__).resolve().parents[2] / "docs" / "examples"


def test_example_campaign_manifest_is_valid(tmp_path: Path) -> None:
    data = yaml.safe_load((EXAMPLES / "campaign.yaml").read_text("utf-8"))
    CampaignManifest.from_data(data)  # the schema alone
    shutil.copy(EXAMPLES / "campaign.yaml", tmp_path)
    shutil.copy(EXAMPLES / "rig-1.yaml", tmp_path)
    frames = tmp_path / "frames" / "rig-1" / "milk"
    frames.mkdir(parents=True)
    with pytest.raises(ManifestError, match="matches no file"):
        CampaignManifest.from_file(tmp_path / "campaign.yaml")
    for i in range(3):
        (frames / f"milk_e{i}.dng").write_bytes(b"")
    m = CampaignManifest.from_file(tmp_path / "campaign.yaml")
    assert m.campaign == "2026-12-milk"
    assert [r.id for r in m.rigs] == ["rig-1"] and [c.rig for c in m.captures] == ["rig-1"]
    medium = m.media[0]
    assert medium.coefficients is not None
    st, ss = medium.coefficients.sigma_t, medium.coefficients.sigma_s
    assert len(st) == len(ss) == 3 and all(0 < s <= t for s, t in zip(ss, st, strict=True))


def test_example_rig_is_calibrated() -> None:
    cal = RigCalibration.model_validate(yaml.safe_load((EXAMPLES / "rig-1.yaml").read_text("utf-8")))
    assert cal.rig_id == "rig-1" and cal.mapping is not None and cal.screen_response is not None
    assert cal.mapping.residual_rms_px < 0.1
    assert cal.screen_response.values[0] == pytest.approx(1.0)
    assert cal.read_noise_dn and cal.gain_e_per_dn
