"""The demo campaign's manifest: valid, with apple juice's impossible blue coefficients corrected visibly."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from phasecat.schemas.campaign import CampaignManifest, ManifestError
from phasecat.services.demo_campaign import MEDIA, RIGS, manifest_yaml


def test_demo_manifest_is_valid_and_names_the_miscalibrated_rig() -> None:
    text = manifest_yaml()
    m = CampaignManifest.from_data(yaml.safe_load(text))
    assert [x.slug for x in m.media] == [x.slug for x in MEDIA]
    assert len(m.captures) == len(MEDIA) * len(RIGS) == 9
    assert [r.rig_id for r in RIGS if r.miscalibrated] == ["rig-c"]


def test_apple_juice_correction_is_visible_and_the_printed_values_are_refused() -> None:
    text = manifest_yaml()
    assert "B corrected: printed sigma_s 0.041 > sigma_t 0.015 is impossible" in text
    data = yaml.safe_load(text)
    juice = next(x for x in data["media"] if x["slug"] == "apple-juice-diluted")
    assert "transposed" in juice["conditions"]["notes"]
    assert juice["coefficients"]["sigma_t"][2] == 0.041 and juice["coefficients"]["sigma_s"][2] == 0.015
    juice["coefficients"]["sigma_t"][2], juice["coefficients"]["sigma_s"][2] = 0.015, 0.041  # as printed
    with pytest.raises(ManifestError, match=r"coefficients: sigma_s\[2\] = 0.041 mm⁻¹ exceeds sigma_t\[2\] = 0.015"):
        CampaignManifest.from_data(data)


def test_the_demo_readme_names_the_band_the_curve_plots_draw() -> None:
    from phasecat.pipelines.plotting import BAND_SIGMA
    from phasecat.services.demo import DEMO_README

    curves = DEMO_README.split("campaign-report/index.html", 1)[1].split("their inverse-variance", 1)[0]
    assert f"±{BAND_SIGMA:g}σ band" in curves, curves


def test_registered_media_carry_the_manifests_conditions(tmp_path: Path) -> None:
    from phasecat.services.campaign import register_media
    from phasecat.services.catalogue.repository import Catalogue

    manifest = CampaignManifest.from_data(yaml.safe_load(manifest_yaml()))
    url = f"sqlite:///{tmp_path / 'catalogue.sqlite'}"
    register_media(manifest, url)
    for medium in manifest.media:
        stored = Catalogue.from_url(url).get_medium(medium.slug).conditions
        wanted = medium.conditions.model_dump(exclude_none=True)
        assert (stored.model_dump(exclude_none=True) if stored else {}) == wanted, medium.slug
    assert any(m.conditions.dilution for m in manifest.media), "the demo states dilutions"
