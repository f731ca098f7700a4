"""Typed extraction options and measurement conditions: an unknown key is refused with the nearest valid
name, on every surface (the models, the CLI, a campaign manifest, the catalogue HTTP API); the result key
derives from the typed options, defaults filled in."""

from __future__ import annotations

import copy
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from phasecat import schemas as s
from phasecat.schemas.campaign import CampaignManifest, ManifestError
from phasecat.schemas.common import UNKNOWN_KEY, PhasecatModel, SuggestUnknownKeys, one_line

CAL = s.RigCalibration(rig_id="r", depth_mm=50, pixel_pitch_mm=0.2)
FRAME = s.FrameRef(sha256="a" * 64, object_key="frames/a", size_bytes=10, rig_id="r", medium="milk", campaign="c")


def _key(options: s.ExtractionOptions) -> str:
    req = s.ExtractionRequest(frame_set_id="s", medium="milk", campaign="c", frames=[FRAME], calibration=CAL,
                              options=options)
    return req.result_key("extract-1.2.1")


def _refusal(model: type[PhasecatModel], data: dict[str, Any]) -> str:
    with pytest.raises(ValidationError) as info:
        model.model_validate(data)
    return one_line(info.value)


# ---------------------------------------------------------------- the models


def test_an_unknown_option_is_refused_with_the_nearest_name() -> None:
    assert _refusal(s.ExtractionOptions, {"ms_photon": 1000}) == "ms_photon: unknown option; did you mean ms_photons?"
    # a message of the free-mapping days is read as the typed fields, and checked the same way
    assert _refusal(s.ExtractionOptions, {"extra": {"ms_photon": 1000}}) == (
        "ms_photon: unknown option; did you mean ms_photons?")
    assert _refusal(s.ExtractionOptions, {"regularisation": "gcv"}) == (
        "regularisation: unknown option; did you mean regularisation_rule?")
    assert _refusal(s.ExtractionOptions, {"zzz": 1}) == "zzz: unknown option", "no name is near: none is offered"


def test_the_refusal_keeps_the_other_errors_and_the_location_of_a_nested_key() -> None:
    with pytest.raises(ValidationError) as info:
        s.ExtractionRequest.model_validate({
            "frame_set_id": "s", "medium": "milk", "campaign": "c", "frames": [FRAME.model_dump()],
            "calibration": CAL.model_dump(), "options": {"ms_photon": 1000, "n_theta": 2}})
    errors = {".".join(map(str, e["loc"])): e for e in info.value.errors()}
    assert errors["options.ms_photon"]["type"] == UNKNOWN_KEY
    assert errors["options.ms_photon"]["ctx"] == {"key": "ms_photon", "suggestion": "ms_photons"}
    assert "options.n_theta" in errors, "the other error of the same message is reported with it"
    assert "options.ms_photon: unknown option; did you mean ms_photons?" in one_line(info.value)


class _Tank(SuggestUnknownKeys, PhasecatModel):
    depth_mm: float = 1.0
    width_mm: float = 1.0


def test_any_model_takes_the_refusal_from_the_mixin() -> None:
    assert _refusal(_Tank, {"depht_mm": 3}) == "depht_mm: unknown field; did you mean depth_mm?"
    assert _refusal(_Tank, {"width_mm": "x", "widht_mm": 3}) == (
        "width_mm: Input should be a valid number, unable to parse string as a number (got 'x'); "
        "widht_mm: unknown field; did you mean width_mm?")


def test_default_options_give_the_key_of_no_options_and_the_key_they_always_had() -> None:
    explicit = s.ExtractionOptions(**{name: s.ExtractionOptions.model_fields[name].get_default(call_default_factory=True)
                                      for name in s.TUNING_FIELDS})
    written = s.ExtractionOptions(regularisation_rule="evidence", ms_method="fit", ms_max_iterations=16, ms_seed=1,
                                  ms_photons=400_000)
    legacy = s.ExtractionOptions.model_validate({"extra": {}})
    assert _key(s.ExtractionOptions()) == _key(explicit) == _key(written) == _key(legacy)
    # the keys computed while the tuning was a free mapping ("extra": {} and "extra": {"ms_photons": 200000})
    assert _key(s.ExtractionOptions()) == "521eb740f5654577c277865fb0ca8383e7d6990f36c1b24484214f48f057b126"
    assert _key(s.ExtractionOptions(ms_photons=200_000)) == (
        "02f903d3ef280c0c0c019ae27a7ef3830aaa4267b351a14f408081e0c7fdbed0")
    assert _key(s.ExtractionOptions(ms_photons=200_000)) != _key(s.ExtractionOptions())
    assert _key(s.ExtractionOptions(normalisation="sphere")) != _key(s.ExtractionOptions())


def test_the_key_changes_when_a_default_changes() -> None:
    """The key names what differs from a frozen record of the defaults, not from the current defaults."""
    before = _key(s.ExtractionOptions())
    opts = s.ExtractionOptions()
    object.__setattr__(opts, "ms_photons", 800_000)  # as if the default had become 800 000
    assert _key(opts) != before


@pytest.mark.parametrize(("field", "bad", "needle"), [
    ("regularisation_rule", "gvc", "'evidence', 'gcv' or 'discrepancy'"),
    ("normalisation", "beams", "'auto', 'beam' or 'sphere'"),
    ("ms_method", "newton", "'fit' or 'fixed_point'"),
    ("ms_max_iterations", 0, "greater than or equal to 1"),
    ("ms_max_iterations", 1001, "less than or equal to 1000"),
    ("ms_seed", -1, "greater than or equal to 0"),
    ("ms_photons", 999, "greater than or equal to 1000"),
    ("ms_photons", 2_000_000_000, "less than or equal to 1000000000"),
    ("ms_photons", 1.5, "integer"),
    ("ms_max_ratio", 0.0, "greater than 0"),
    ("ms_max_ratio", math.nan, "(got nan)"),
    ("ms_max_ratio", math.inf, "finite"),
    ("ms_final_photons", 10, "greater than or equal to 1000"),
])
def test_each_tuning_field_checks_its_bounds(field: str, bad: Any, needle: str) -> None:
    text = _refusal(s.ExtractionOptions, {field: bad})
    assert text.startswith(f"{field}: ") and needle in text, text


def test_the_typed_fields_and_the_free_mapping_agree() -> None:
    legacy = s.ExtractionOptions.model_validate({"extra": {
        "regularisation_rule": "gcv", "normalisation": "beam", "ms_method": "fixed_point", "ms_max_iterations": 4,
        "ms_seed": 7, "ms_photons": 100_000, "ms_max_ratio": math.inf, "ms_final_photons": 300_000}})
    assert legacy == s.ExtractionOptions(regularisation_rule="gcv", normalisation="beam", ms_method="fixed_point",
                                         ms_max_iterations=4, ms_seed=7, ms_photons=100_000, ms_final_photons=300_000)
    assert legacy.ms_max_ratio is None, "∞ (no limit) of the mapping is None"
    again = s.ExtractionOptions.model_validate_json(legacy.model_dump_json())
    assert again == legacy and "extra" not in legacy.model_dump()
    assert "both" in _refusal(s.ExtractionOptions, {"ms_seed": 1, "extra": {"ms_seed": 2}})


def test_unknown_conditions_are_refused_with_the_nearest_name() -> None:
    assert _refusal(s.MeasurementConditions, {"dilutoin": 4}) == "dilutoin: unknown condition; did you mean dilution?"
    assert _refusal(s.Provenance, {"source": "x", "conditions": {"temprature_c": 20}}) == (
        "conditions.temprature_c: unknown condition; did you mean temperature_c?")
    result = {"method": "inverse", "algorithm_version": "x", "channels": [], "conditions": {"bsae": "milk"}}
    assert "conditions.bsae: unknown condition; did you mean base?" in _refusal(s.ExtractionResult, result)


def test_conditions_of_older_results_still_load() -> None:
    assert s.MeasurementConditions(dilution="1/100").dilution == 100.0
    assert s.MeasurementConditions(dilution="1:400").dilution == 400.0
    assert s.MeasurementConditions.model_validate({"dilution_factor": 50}).dilution == 50.0
    assert s.MeasurementConditions.model_validate({"volume_fraction": 0.05}).dilution == pytest.approx(20.0)
    assert "dilution" in _refusal(s.MeasurementConditions, {"dilution": "1/0"})
    prov = s.Provenance(source="extraction", conditions={"dilution": "1:400", "temperature_c": 20})
    assert prov.conditions == {"temperature_c": 20.0, "dilution": 400.0}, "kept as the fields that are set"
    assert s.Provenance(source="extraction", conditions={}).conditions is None


def test_result_conditions_are_typed_and_stored_as_the_fields_set() -> None:
    table = {"channel": "G", "theta": [0.0, math.pi], "values": [1 / (4 * math.pi)] * 2, "g": 0.0}
    base = {"method": "inverse", "algorithm_version": "x", "channels": [table]}
    old = s.ExtractionResult.model_validate({**base, "conditions": {}})
    assert old.conditions is None, "an empty mapping (the old default) is no conditions"
    res = s.ExtractionResult.model_validate({**base, "conditions": {"dilution": "1/100", "temperature_c": 20}})
    assert res.conditions == s.MeasurementConditions(dilution=100, temperature_c=20)
    assert res.model_dump(mode="json")["conditions"] == {"temperature_c": 20.0, "dilution": 100.0}
    assert s.ExtractionResult.model_validate_json(res.model_dump_json()) == res


MANIFEST: dict[str, Any] = {
    "campaign": "winter-2026",
    "media": [{"slug": "milk", "name": "Whole milk", "conditions": {"dilution": 400}}],
    "rigs": [{"id": "rig-a", "calibration": {"depth_mm": 50, "pixel_pitch_mm": 0.1}},
             {"id": "rig-b", "calibration": {"depth_mm": 40, "pixel_pitch_mm": 0.1}}],
    "captures": [{"medium": "milk", "rig": "rig-a", "frames": "a/*.dng"},
                 {"medium": "milk", "rig": "rig-b", "frames": "b/*.dng"}],
}


def test_a_manifest_names_the_nearest_option_and_condition() -> None:
    data = copy.deepcopy(MANIFEST)
    data["media"][0]["conditions"]["dilutoin"] = 4
    data["captures"][1]["conditions"] = {"temprature_c": 22.0}
    data["extraction"] = {"method": "inverse", "ms_photon": 1000}
    with pytest.raises(ManifestError) as info:
        CampaignManifest.from_data(data, source="campaign.yaml")
    text = str(info.value)
    assert "media[0].conditions.dilutoin: unknown condition; did you mean dilution?" in text, text
    assert "captures[1].conditions.temprature_c: unknown condition; did you mean temperature_c?" in text, text
    assert "extraction.ms_photon: unknown option; did you mean ms_photons?" in text, text
    assert "\n" not in text
    data = copy.deepcopy(MANIFEST)
    data["extraction"] = {"ms_photons": 200_000, "regularisation_rule": "gcv"}
    m = CampaignManifest.from_data(data)
    assert (m.extraction_options().ms_photons, m.extraction_options().regularisation_rule) == (200_000, "gcv")


# ---------------------------------------------------------------- the command line


def _phasecat(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "phasecat.services.cli", *argv], capture_output=True, text=True,
                          timeout=300, env=dict(os.environ))


def test_extract_refuses_an_unknown_option_in_one_line(tmp_path: Path) -> None:
    """Options and conditions are checked before any frame is read (the frame need not exist)."""
    argv = ["extract", str(tmp_path / "f.dng"), "--depth-mm", "50", "--pixel-pitch-mm", "0.1",
            "--out", str(tmp_path / "r.json"), "--no-progress"]
    proc = _phasecat(*argv, "--option", "ms_photon=1000")
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == "phasecat extract: error: --option ms_photon: unknown option; did you mean ms_photons?"
    proc = _phasecat(*argv, "--conditions", "dilutoin=4")
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == "phasecat extract: error: --conditions dilutoin: unknown condition; did you mean dilution?"
    assert not (tmp_path / "r.json").exists()


def test_extract_names_the_flag_and_the_bad_value(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from phasecat.services.cli import main

    argv = ["extract", str(tmp_path / "f.dng"), "--depth-mm", "50", "--pixel-pitch-mm", "0.1",
            "--out", str(tmp_path / "r.json"), "--no-progress"]
    assert main([*argv, "--option", "ms_photons=10", "regularisation_rule=gvc"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert "--option ms_photons: Input should be greater than or equal to 1000 (got '10')" in err, err
    assert "--option regularisation_rule: Input should be 'evidence', 'gcv' or 'discrepancy' (got 'gvc')" in err, err
    assert main([*argv, "--option", "method=exact"]) == 2
    assert "--option method: set it with --method" in capsys.readouterr().err
    # valid options pass the check and the command goes on to read the frame
    assert main([*argv, "--option", "ms_photons=200000", "normalisation=sphere"]) == 2
    assert "frame file not found" in capsys.readouterr().err


def test_catalogue_medium_conditions_name_the_nearest_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from phasecat.services.cli import main

    db = ["--database-url", f"sqlite:///{tmp_path / 'catalogue.sqlite'}"]
    assert main(["catalogue", "medium", "set", "milk", "--conditions", "dilution=400", "temperature_c=21.5",
                 "base=whole milk", *db]) == 0
    assert "conditions=temperature_c=21.5,dilution=400,base=whole milk" in capsys.readouterr().out
    assert main(["catalogue", "medium", "set", "milk", "--conditions", "dilutoin=4", *db]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "did you mean dilution?" in err and "dilutoin" in err, err


# ---------------------------------------------------------------- the HTTP API


def test_the_api_answers_an_unknown_key_with_a_problem_naming_the_nearest(tmp_path: Path) -> None:
    from phasecat.services.catalogue.api import create_app
    from phasecat.services.catalogue.settings import CatalogueSettings
    from phasecat.testing.catalogue import TOKENS, WRITE, hg_table

    settings = CatalogueSettings(database_url=f"sqlite:///{tmp_path / 'catalogue.sqlite'}", api_tokens=TOKENS)
    with TestClient(create_app(settings)) as client:
        r = client.put("/api/v1/media/milk", json={"name": "Milk", "conditions": {"dilutoin": 4}}, headers=WRITE)
        assert r.status_code == 422 and r.headers["content-type"].startswith("application/problem+json")
        body = r.json()
        assert body["detail"] == "body.conditions.dilutoin: unknown condition; did you mean dilution?", body
        assert body["errors"][0]["type"] == UNKNOWN_KEY
        table = hg_table(0.8, "G").model_dump(mode="json")
        result = {"kind": "extraction_result", "method": "inverse", "algorithm_version": "x", "channels": [table],
                  "conditions": {"temprature_c": 20}}
        r = client.post("/api/v1/media/milk/phase-functions", json=result, headers=WRITE)
        assert r.status_code == 422, r.text
        assert r.json()["detail"] == (
            "body.extraction_result.conditions.temprature_c: unknown condition; did you mean temperature_c?")
        assert client.get("/api/v1/media/milk").status_code == 404, "nothing was stored"
