"""Hostile manifests: every path field stays inside the manifest's folder (links resolved), the file and
its lists are capped, and numbers are strict, finite and physical — each refusal names the field and value."""

from __future__ import annotations

import copy
import os
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from phasecat.schemas.campaign import MAX_CAPTURES, MAX_MANIFEST_BYTES, CampaignManifest, ManifestError

BASE: dict[str, Any] = {
    "campaign": "c1", "channels": ["G"],
    "media": [{"slug": "m1", "name": "medium one", "coefficients": {"sigma_t": [0.02], "sigma_s": [0.018]}}],
    "rigs": [{"id": "rig-a", "calibration": "rig-a.yaml"}],
    "captures": [{"medium": "m1", "rig": "rig-a", "frames": "frames/*.dng", "dark": "darks/*.dng"}],
}


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    root = tmp_path / "campaign"
    (root / "frames").mkdir(parents=True)
    (root / "darks").mkdir()
    (root / "rig-a.yaml").write_text("depth_mm: 40\npixel_pitch_mm: 0.12\n", encoding="utf-8")
    (root / "frames" / "f0.dng").write_bytes(b"frame")
    (root / "darks" / "d0.dng").write_bytes(b"dark")
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "secret.dng").write_bytes(b"not the campaign's")
    (outside / "cal.yaml").write_text("depth_mm: 40\npixel_pitch_mm: 0.12\n", encoding="utf-8")
    return root


def load(folder: Path, data: dict[str, Any]) -> CampaignManifest:
    path = folder / "campaign.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return CampaignManifest.from_file(path)


def refused(folder: Path, data: dict[str, Any]) -> str:
    with pytest.raises(ManifestError) as info:
        load(folder, data)
    return str(info.value)


def with_(path: tuple[Any, ...], value: Any) -> dict[str, Any]:
    data = copy.deepcopy(BASE)
    target: Any = data
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return data


def test_the_base_manifest_is_valid(folder: Path) -> None:
    m = load(folder, BASE)
    assert [p.name for p in m.capture_frames(0)] == ["f0.dng"] and [p.name for p in m.capture_darks(0)] == ["d0.dng"]


@pytest.mark.parametrize(("field", "value"), [
    (("captures", 0, "frames"), "../outside/*.dng"),
    (("captures", 0, "dark"), "../outside/*.dng"),
    (("captures", 0, "dark"), "/etc/*"),
    (("rigs", 0, "calibration"), "../outside/cal.yaml"),
    (("rigs", 0, "calibration"), "/etc/passwd"),
])
def test_every_path_field_is_relative_and_inside(folder: Path, field: tuple[Any, ...], value: str) -> None:
    msg = refused(folder, with_(field, value))
    where = ".".join(str(k) for k in field if not isinstance(k, int)).replace("captures.", "captures[0].")
    where = where.replace("rigs.", "rigs[0].")
    assert f"{where} = {value!r} must be relative to the manifest, inside its folder" in msg, msg


@pytest.mark.parametrize("field", ["frames", "dark", "calibration"])
def test_links_pointing_outside_the_folder_are_refused(folder: Path, field: str) -> None:
    outside = folder.parent / "outside"
    if field == "calibration":
        os.symlink(outside / "cal.yaml", folder / "linked.yaml")
        data, where = with_(("rigs", 0, "calibration"), "linked.yaml"), "rigs[0].calibration"
    else:
        sub = "frames" if field == "frames" else "darks"
        os.symlink(outside / "secret.dng", folder / sub / "linked.dng")
        (folder / sub / ("f0.dng" if field == "frames" else "d0.dng")).unlink()
        data, where = BASE, f"captures[0].{field}"
    msg = refused(folder, data)
    assert where in msg and "is a link to" in msg and "outside the manifest's folder" in msg, msg


def test_links_inside_the_folder_are_followed(folder: Path) -> None:
    os.symlink(folder / "frames" / "f0.dng", folder / "frames" / "f1.dng")
    assert len(load(folder, BASE).capture_frames(0)) == 2


def test_an_oversized_manifest_file_is_refused_before_it_is_parsed(folder: Path) -> None:
    path = folder / "campaign.yaml"
    path.write_text(yaml.safe_dump(BASE) + "#" * MAX_MANIFEST_BYTES + "\n", encoding="utf-8")
    with pytest.raises(ManifestError, match=f"is larger than {MAX_MANIFEST_BYTES} bytes"):
        CampaignManifest.from_file(path)


def test_too_many_captures_are_refused_at_once(folder: Path) -> None:
    data = with_(("captures",), [BASE["captures"][0]] * 150_000)
    t0 = time.monotonic()
    with pytest.raises(ManifestError, match=f"captures has 150000 entries; a manifest holds at most {MAX_CAPTURES}"):
        CampaignManifest.from_data(data, base_dir=folder)
    assert time.monotonic() - t0 < 2


@pytest.mark.parametrize(("field", "value", "says"), [
    (("rigs", 0, "calibration"), {"depth_mm": True, "pixel_pitch_mm": 0.1}, "rigs[0].calibration.depth_mm"),
    (("rigs", 0, "calibration"), {"depth_mm": "30", "pixel_pitch_mm": 0.1}, "'30'"),
    (("rigs", 0, "calibration"), {"depth_mm": 1e308, "pixel_pitch_mm": 0.1}, "1e+308"),
    (("rigs", 0, "calibration"), {"depth_mm": float("nan"), "pixel_pitch_mm": 0.1}, "depth_mm"),
    (("rigs", 0, "calibration"), {"depth_mm": 30, "pixel_pitch_mm": 0.1, "n_medium": 0.5}, "n_medium"),
    (("media", 0, "coefficients"), {"sigma_t": [True], "sigma_s": [0.0]}, "media[0].coefficients.sigma_t[0]"),
    (("media", 0, "coefficients"), {"sigma_t": [1e300], "sigma_s": [0.0]}, "1e+300"),
    (("media", 0, "conditions"), {"temperature_c": "20"}, "media[0].conditions.temperature_c"),
    (("media", 0, "conditions"), {"dilution": True}, "media[0].conditions.dilution"),
    (("captures", 0, "conditions"), {"temperature_c": 1e308}, "captures[0].conditions.temperature_c"),
    (("consistency",), {"min_rigs": True}, "consistency.min_rigs"),
    (("consistency",), {"chi2_threshold": "2"}, "consistency.chi2_threshold"),
])
def test_numbers_are_strict_finite_and_physical(folder: Path, field: tuple[Any, ...], value: Any, says: str) -> None:
    msg = refused(folder, with_(field, value))
    assert says in msg, msg


def test_a_calibration_files_numbers_are_as_strict(folder: Path) -> None:
    (folder / "rig-a.yaml").write_text("depth_mm: true\npixel_pitch_mm: 0.12\n", encoding="utf-8")
    msg = refused(folder, BASE)
    assert "rigs[0].calibration = 'rig-a.yaml'" in msg and "depth_mm" in msg and "True" in msg, msg


def test_integers_are_still_numbers(folder: Path) -> None:
    m = load(folder, with_(("rigs", 0, "calibration"), {"depth_mm": 30, "pixel_pitch_mm": 1}))
    assert m.calibration("rig-a").depth_mm == 30.0
