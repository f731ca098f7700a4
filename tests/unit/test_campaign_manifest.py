"""The campaign manifest: what it accepts, and each refusal naming the field and the value."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
import yaml

from phasecat.schemas import Channel, json_schemas
from phasecat.schemas.campaign import CampaignManifest, ManifestError, MeasurementConditions

MANIFEST: dict[str, Any] = {
    "campaign": "winter-2026",
    "channels": ["R", "G", "B"],
    "media": [
        {
            "slug": "milk-diluted",
            "name": "Whole milk, diluted 1:400",
            "conditions": {"temperature_c": 21.5, "dilution": 400, "base": "whole milk, 3.5 % fat"},
            "coefficients": {"sigma_t": [0.0040, 0.0046, 0.0054], "sigma_s": [0.0039, 0.0045, 0.0053]},
        },
        {"slug": "wine-diluted", "name": "Red wine, diluted 1:10", "conditions": {"camera": "X-T5 + 35 mm"}},
    ],
    "rigs": [
        {"id": "rig-a", "calibration": "rig-a.yaml"},
        {"id": "rig-b", "calibration": {"depth_mm": 50, "pixel_pitch_mm": 0.1}},
    ],
    "captures": [
        {"medium": "milk-diluted", "rig": "rig-a", "frames": "frames/rig-a/milk/*.dng"},
        {"medium": "milk-diluted", "rig": "rig-b", "frames": "frames/rig-b/milk/*.dng",
         "conditions": {"temperature_c": 22.0}},
        {"medium": "wine-diluted", "rig": "rig-b", "frames": ["frames/rig-b/wine/*.dng"]},
    ],
}


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    (tmp_path / "rig-a.yaml").write_text("depth_mm: 40\npixel_pitch_mm: 0.12\n", encoding="utf-8")
    for sub in ("rig-a/milk", "rig-b/milk", "rig-b/wine"):
        d = tmp_path / "frames" / sub
        d.mkdir(parents=True)
        for i in range(2):
            (d / f"f{i}.dng").write_bytes(b"not read at validation")
    return tmp_path


def write(folder: Path, data: dict[str, Any]) -> Path:
    path = folder / "campaign.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def refusal(folder: Path, data: dict[str, Any]) -> str:
    with pytest.raises(ManifestError) as info:
        CampaignManifest.from_file(write(folder, data))
    return str(info.value)


def test_valid_manifest_resolves_calibrations_frames_and_conditions(folder: Path) -> None:
    m = CampaignManifest.from_file(write(folder, MANIFEST))
    assert m.campaign == "winter-2026" and m.channels == [Channel.R, Channel.G, Channel.B]
    a, b = m.calibration("rig-a"), m.calibration("rig-b")
    assert (a.rig_id, a.depth_mm, a.pixel_pitch_mm) == ("rig-a", 40.0, 0.12)
    assert (b.rig_id, b.depth_mm) == ("rig-b", 50.0)
    assert [p.name for p in m.capture_frames(0)] == ["f0.dng", "f1.dng"]
    assert m.capture_frames(2)[0].parent == folder / "frames" / "rig-b" / "wine"
    coef = m.coefficients("milk-diluted")
    assert coef is not None and coef[Channel.B].sigma_s == 0.0053
    assert m.coefficients("wine-diluted") is None
    # a capture's own conditions override the medium's, field by field
    assert m.conditions(1) == MeasurementConditions(temperature_c=22.0, dilution=400, base="whole milk, 3.5 % fat")
    assert m.conditions(0).temperature_c == 21.5
    assert m.extraction_options().channels == m.channels


#: One invalid edit (or two) of the manifest → what the refusal must name: the field and the value.
REFUSALS: dict[str, tuple[list[tuple[tuple[str | int, ...], Any]], list[str]]] = {
    "sigma_s_above_sigma_t": (
        [(("media", 0, "coefficients"), {"sigma_t": [0.011, 0.014, 0.015], "sigma_s": [0.009, 0.011, 0.041]})],
        ["media[0].coefficients", "sigma_s[2] = 0.041", "sigma_t[2] = 0.015"]),
    "unknown_rig": ([(("captures", 0, "rig"), "rig-z")], ["captures[0].rig = 'rig-z'", "rig-a, rig-b"]),
    "unknown_medium": ([(("captures", 2, "medium"), "beer")], ["captures[2].medium = 'beer'"]),
    "capture_with_no_frames": ([(("captures", 1, "frames"), "frames/rig-b/milk/*.nef")],
                               ["captures[1].frames = 'frames/rig-b/milk/*.nef' matches no file"]),
    "duplicated_slug": ([(("media", 1, "slug"), "milk-diluted")],
                        ["media[1].slug = 'milk-diluted' duplicates media[0].slug"]),
    "duplicated_rig_and_pair": ([(("rigs", 1, "id"), "rig-a"), (("captures", 1, "rig"), "rig-a")],
                                ["rigs[1].id = 'rig-a' duplicates rigs[0].id",
                                 "captures[1] repeats (medium 'milk-diluted', rig 'rig-a')"]),
}


@pytest.mark.parametrize("edits,needles", list(REFUSALS.values()), ids=list(REFUSALS))
def test_invalid_manifest_is_refused_naming_field_and_value(
    folder: Path, edits: list[tuple[tuple[str | int, ...], Any]], needles: list[str]
) -> None:
    data = copy.deepcopy(MANIFEST)
    for (*path, key), value in edits:
        target: Any = data
        for step in path:
            target = target[step]
        target[key] = value
    text = refusal(folder, data)
    for needle in needles:
        assert needle in text, (needle, text)


def test_field_level_refusals(folder: Path) -> None:
    data = copy.deepcopy(MANIFEST)
    data["media"][0]["coefficients"]["sigma_t"] = [0.004, 0.0046]
    data["media"][0]["conditions"]["dilution"] = 0.5
    data["media"][1]["slug"] = "Red Wine"
    data["media"][1]["colour"] = "red"
    text = refusal(folder, data)
    assert "media[0].conditions.dilution" in text and "0.5" in text, text
    assert "media[1].slug" in text and "'Red Wine'" in text, text
    assert "media[1].colour" in text, text
    data = copy.deepcopy(MANIFEST)
    data["media"][0]["coefficients"]["sigma_t"] = [0.004, 0.0046]
    data["media"][0]["coefficients"]["sigma_s"] = [0.004, 0.0045]
    assert "media[0].coefficients.sigma_t has 2 values but channels = ['R', 'G', 'B']" in refusal(folder, data)


def test_bad_calibration_and_paths_outside_the_folder_are_refused(folder: Path) -> None:
    data = copy.deepcopy(MANIFEST)
    data["rigs"][0]["calibration"] = "missing.yaml"
    data["captures"][2]["frames"] = "../elsewhere/*.dng"
    text = refusal(folder, data)
    assert "rigs[0].calibration = 'missing.yaml'" in text and "cannot be read" in text, text
    assert "captures[2].frames = '../elsewhere/*.dng' must be relative to the manifest" in text, text


def test_inline_calibration_refusal_names_the_field(folder: Path) -> None:
    data = copy.deepcopy(MANIFEST)
    data["rigs"][1]["calibration"] = {"depth_mm": -5, "pixel_pitch_mm": 0.1}
    text = refusal(folder, data)
    assert "rigs[1].calibration.depth_mm: Input should be greater than 0 (got -5)" in text, text
    assert "valid string" not in text, text


def test_not_yaml_or_not_a_mapping(folder: Path) -> None:
    path = folder / "campaign.yaml"
    path.write_text("campaign: [unclosed\n", encoding="utf-8")
    with pytest.raises(ManifestError, match="not valid YAML"):
        CampaignManifest.from_file(path)
    path.write_text("- a\n- b\n", encoding="utf-8")
    with pytest.raises(ManifestError, match="expected a mapping"):
        CampaignManifest.from_file(path)


def test_manifest_schema_is_exported() -> None:
    schemas = json_schemas()
    assert "CampaignManifest.json" in schemas and "CampaignReport.json" in schemas
    assert "temperature_c" in schemas["CampaignManifest.json"]


def test_conditions_reason_and_parents_do_not_change_the_result_key() -> None:
    from phasecat.schemas import ExtractionRequest, FrameRef, RigCalibration

    frame = FrameRef(sha256="a" * 64, object_key="frames/aa/" + "a" * 64, size_bytes=1, rig_id="rig-a",
                     medium="milk", campaign="c")
    req = ExtractionRequest(frame_set_id="s", medium="milk", campaign="c", frames=[frame],
                            calibration=RigCalibration(rig_id="rig-a", depth_mm=50, pixel_pitch_mm=0.1))
    other = req.model_copy(update={"conditions": MeasurementConditions(temperature_c=20.0), "reason": "why",
                                   "parent_versions": {Channel.G: 3}, "publish_status": "draft"})
    assert other.result_key("v1") == req.result_key("v1")
    assert req.model_copy(update={"options": req.options.model_copy(update={"n_theta": 91})}).result_key("v1") \
        != req.result_key("v1")
