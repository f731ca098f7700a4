"""``phasecat.extract`` takes what ``phasecat extract`` takes: the same keyword set (compared with the CLI's
parser, so that the two stay in sync), the same defaults, the same result for the same options, and the
same refusals in one line."""

from __future__ import annotations

import argparse
import inspect
import json
from pathlib import Path

import pytest

import phasecat
from phasecat.schemas import ExtractionResult
from phasecat.services.cli import build_parser, main
from phasecat.services.commands._help import all_parsers
from tests.support.frames import flagged_frame

#: CLI option (argparse dest) → keyword of phasecat.extract, where the names differ
RENAMED = {"exposures": "exposure_times_s", "option": "options", "no_progress": "progress"}
#: CLI options without a keyword, and why
CLI_ONLY = {"json": "the summary on stdout: the function returns the result itself"}


def _cli_actions() -> dict[str, argparse.Action]:
    parser = all_parsers(build_parser(only="extract"))["phasecat extract"]
    return {a.dest: a for a in parser._actions if a.dest != "help"}


def test_every_cli_option_is_a_keyword_and_back() -> None:
    keywords = set(inspect.signature(phasecat.extract).parameters)
    cli = {RENAMED.get(dest, dest) for dest in _cli_actions() if dest not in CLI_ONLY}
    assert cli - keywords == set(), f"phasecat extract options without a keyword: {sorted(cli - keywords)}"
    assert keywords - cli == set(), f"keywords of phasecat.extract the CLI lacks: {sorted(keywords - cli)}"
    doc = phasecat.extract.__doc__ or ""
    for name in keywords:  # every keyword documented
        assert name in doc, name


def test_shared_defaults_agree() -> None:
    params = inspect.signature(phasecat.extract).parameters
    for dest, action in _cli_actions().items():
        if dest in CLI_ONLY or dest in RENAMED or dest == "frames":
            continue
        default = params[dest].default
        cli_default = action.default if action.default is not False else False
        if isinstance(cli_default, list):
            cli_default, default = list(cli_default), list(default)
        assert default == cli_default, (dest, default, cli_default)


@pytest.fixture(scope="module")
def frame(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny frame of noise and a spot: extraction takes about a second and flags errors."""
    return flagged_frame(tmp_path_factory.mktemp("frame"))


@pytest.fixture(scope="module")
def bracket(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    """A small synthetic HG capture (three exposures as DNG)."""
    from phasecat.pipelines.synth import write_frame_set

    capture = phasecat.synth_frame(phase="hg:0.85", depth_mm=50, sigma_t=0.01, sigma_s=0.009, size=(300, 200),
                                   pixel_pitch_mm=0.3, exposures_s=[1 / 500, 1 / 50, 1 / 5])
    written = write_frame_set(tmp_path_factory.mktemp("bracket") / "c.dng", capture)
    return [str(f) for f in written.frames]


def test_same_options_same_result_as_the_cli(bracket: list[str], tmp_path: Path) -> None:
    cli_out = tmp_path / "cli.json"
    assert main(["extract", *bracket, "--depth-mm", "50", "--pixel-pitch-mm", "0.3", "--beam-radius-mm", "0.4",
                 "--screen-radius-mm", "40", "--center", "150,100", "--sigma-t", "0.01", "--sigma-s", "0.009",
                 "--channels", "G,B", "--n-theta", "91", "--ms-correction", "off", "--method", "exact",
                 "--option", "regularisation_rule=gcv", "--medium", "milk", "--conditions", "dilution=1/100",
                 "temperature_c=21", "--out", str(cli_out), "--no-progress"]) == 0
    api_out, plot = tmp_path / "api.json", tmp_path / "api.png"
    result = phasecat.extract(
        bracket, depth_mm=50, pixel_pitch_mm=0.3, beam_radius_mm=0.4, screen_radius_mm=40, center=(150, 100),
        sigma_t=0.01, sigma_s=0.009, channels=["G", "B"], n_theta=91, ms_correction="off", method="exact",
        options={"regularisation_rule": "gcv"}, medium="milk",
        conditions={"dilution": "1/100", "temperature_c": 21}, out=api_out, plot=plot)
    cli = ExtractionResult.model_validate_json(cli_out.read_text())
    assert ExtractionResult.model_validate_json(api_out.read_text()) == result
    assert plot.read_bytes()[:4] == b"\x89PNG"
    assert result.medium == "milk" and result.conditions == cli.conditions
    assert result.conditions is not None and result.conditions.dilution == cli.conditions.dilution  # type: ignore[union-attr]
    assert result.calibration is not None and result.calibration.beam_radius_mm == 0.4
    assert result.calibration.screen_radius_mm == 40 and result.beam_center_px == cli.beam_center_px
    # the coefficients of the extracted channels (the CLI also keeps those given for the others)
    assert {c.value for c in result.coefficients} == {"G", "B"}
    assert result.coefficients == {c: cli.coefficients[c] for c in result.coefficients}
    assert [t.channel.value for t in result.channels] == ["G", "B"] and len(result.channels[0].theta) == 91
    for a, b in zip(result.channels, cli.channels, strict=True):
        assert a.theta == b.theta and a.values == b.values and a.measured == b.measured
    assert [f.code for f in result.quality_flags] == [f.code for f in cli.quality_flags]
    assert result.method.value == "exact" and abs(result.table("G").g - 0.85) < 0.1


def test_strict_raises_with_the_result(frame: Path, tmp_path: Path) -> None:
    out = tmp_path / "r.json"
    with pytest.raises(phasecat.QualityFlagError) as info:
        phasecat.extract([frame], depth_mm=50, pixel_pitch_mm=0.1, strict=True, out=out)
    exc = info.value
    assert exc.flags and all(f.severity == "error" for f in exc.flags)
    assert "\n" not in str(exc) and exc.flags[0].code in str(exc)
    assert ExtractionResult.model_validate_json(out.read_text()) == exc.result  # written all the same
    assert phasecat.extract([frame], depth_mm=50, pixel_pitch_mm=0.1).quality_flags  # not strict: returned


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"options": {"ms_photon": 1000}}, "options.ms_photon: unknown option; did you mean ms_photons?"),
    ({"options": {"method": "exact"}}, "pass it as the keyword method="),
    ({"options": {"ms_photons": -1}}, "options.ms_photons"),
    ({"method": "median"}, "options.method"),
    ({"conditions": {"dilutoin": "1/100"}}, "conditions.dilutoin"),
    ({"medium": "Not A Slug"}, "medium 'Not A Slug' is not a slug"),
    ({"sigma_t": 0.01}, "give both sigma_t and sigma_s"),
    ({"depth_mm": None}, "depth_mm is required"),
    ({"exposure_times_s": [0.1, 0.2]}, "exposure_times_s has 2 values for 1 frames"),
])
def test_refusals_are_one_line_naming_the_keyword(frame: Path, kwargs: dict[str, object], message: str) -> None:
    args: dict[str, object] = {"depth_mm": 50, "pixel_pitch_mm": 0.1, **kwargs}
    with pytest.raises(ValueError) as info:
        phasecat.extract([frame], **args)  # type: ignore[arg-type]
    assert message in str(info.value) and "\n" not in str(info.value), str(info.value)


def test_calibration_file_with_keyword_overrides(frame: Path, tmp_path: Path) -> None:
    cal = tmp_path / "rig.json"
    cal.write_text(json.dumps({"calibration": {"rig_id": "rig-a", "depth_mm": 40, "pixel_pitch_mm": 0.1}}))
    result = phasecat.extract([frame], calibration=cal, depth_mm=50, channels=["G"], ms_correction="off")
    assert result.calibration is not None
    assert (result.calibration.rig_id, result.calibration.depth_mm) == ("rig-a", 50)
