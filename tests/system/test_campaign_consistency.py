"""Inter-rig consistency: synthetic frames through the real extraction, one rig with a wrong geometry.

Two rigs with the correct calibration and a third whose calibration has the depth (or, separately,
the pixel pitch) 5 % too large photograph the same medium; the third must be flagged, the correct
ones must not.  Frames are small (400 × 300, pitch 0.2 mm), one channel, so the module runs in seconds.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from phasecat.pipelines.campaign import (
    RigGeometry,
    angle_scale,
    check_consistency,
    combine_tables,
    geometry_scale,
    rig_chi2,
)
from phasecat.pipelines.extract import extract_frame_set
from phasecat.pipelines.rawio import write_dng
from phasecat.pipelines.synth import SynthFrameSet, expose, synthesize_campaign_frame
from phasecat.schemas import (
    Channel,
    ChannelCoefficients,
    ExtractionOptions,
    PhaseFunctionTable,
    RigCalibration,
)

SIGMA_T, SIGMA_S = 0.02, 0.018
THRESHOLD = 2.0


@pytest.fixture(scope="module")
def capture() -> SynthFrameSet:
    return synthesize_campaign_frame(
        phase="hg:0.8", depth_mm=20.0, sigma_t=SIGMA_T, sigma_s=SIGMA_S, pixel_pitch_mm=0.2, size=(400, 300),
        exposures_s=(1 / 100, 1 / 25), seed=0,
    )


def _extract(capture: SynthFrameSet, directory: Path, seed: int, calibration: RigCalibration) -> PhaseFunctionTable:
    """One noisy exposure bracket of the capture (noise seed ``seed``) extracted with ``calibration``."""
    directory.mkdir(parents=True, exist_ok=True)
    sensor = capture.sensor
    files = []
    for i, t in enumerate(capture.exposure_times_s):
        cfa = expose(capture.irradiance, sensor=sensor, exposure_time_s=t, rng=1000 * seed + i)
        path = directory / f"set{seed}_e{i}.dng"
        write_dng(path, cfa, cfa_pattern=sensor.cfa_pattern, black_level=sensor.black_levels(),
                  white_level=sensor.white_level, exposure_time_s=t)
        files.append(path)
    coefficients = {Channel.G: ChannelCoefficients(sigma_t=SIGMA_T, sigma_s=SIGMA_S)}
    result = extract_frame_set(files, calibration=calibration, options=ExtractionOptions(channels=[Channel.G]),
                               coefficients=coefficients)
    return result.table(Channel.G)


@pytest.fixture(scope="module")
def curves(capture: SynthFrameSet, tmp_path_factory: pytest.TempPathFactory) -> dict[str, PhaseFunctionTable]:
    root = tmp_path_factory.mktemp("rigs")
    good = RigCalibration.model_validate({**capture.truth["calibration"], "rig_id": "rig"})
    wrong_depth = good.model_copy(update={"depth_mm": good.depth_mm * 1.05})
    wrong_pitch = good.model_copy(update={"pixel_pitch_mm": good.pixel_pitch_mm * 1.05})
    return {
        "rig-a": _extract(capture, root / "a", 1, good),
        "rig-b": _extract(capture, root / "b", 2, good),
        "rig-depth": _extract(capture, root / "depth", 3, wrong_depth),
        "rig-pitch": _extract(capture, root / "pitch", 4, wrong_pitch),
        "rig-good": _extract(capture, root / "good", 5, good),
        "rig-depth-2": _extract(capture, root / "depth2", 6, wrong_depth),
    }


def _verdicts(curves: dict[str, PhaseFunctionTable], wrong: str) -> dict[str, object]:
    chosen = {r: {Channel.G: curves[r]} for r in ("rig-a", "rig-b", wrong)}
    return check_consistency(chosen, threshold=THRESHOLD).verdicts  # type: ignore[return-value]


@pytest.mark.parametrize("wrong, hint", [("rig-depth", "depth_mm"), ("rig-pitch", "pixel_pitch_mm")])
def test_rig_with_5_percent_geometry_error_is_flagged(curves: dict[str, PhaseFunctionTable], wrong: str,
                                                      hint: str) -> None:
    verdicts = _verdicts(curves, wrong)
    summary = {r: (round(v.chi2_per_dof or -1, 3), v.flagged) for r, v in verdicts.items()}  # type: ignore[attr-defined]
    bad = verdicts[wrong]
    assert bad.flagged and not bad.used_in_combination, f"{wrong} not flagged: {summary}"  # type: ignore[attr-defined]
    assert bad.chi2_per_dof > THRESHOLD, summary  # type: ignore[attr-defined]
    assert hint in bad.reason and "geometry error" in bad.reason, bad.reason  # type: ignore[attr-defined]
    for good in ("rig-a", "rig-b"):
        v = verdicts[good]
        assert not v.flagged and v.used_in_combination, f"{good} flagged: {v.reason}"  # type: ignore[attr-defined]
        assert v.chi2_per_dof < THRESHOLD / 2, summary  # type: ignore[attr-defined]


def test_angle_scale_recovers_the_geometry_error(curves: dict[str, PhaseFunctionTable]) -> None:
    good = {"rig-a": curves["rig-a"], "rig-b": curves["rig-b"]}
    s_depth, after_depth = angle_scale(curves["rig-depth"], good)
    s_pitch, after_pitch = angle_scale(curves["rig-pitch"], good)
    # Small angles: θ ≈ r/L, so depth × 1.05 → s ≈ 1/1.05, pitch × 1.05 → s ≈ 1.05 (± 2 % for the slant paths).
    assert abs(s_depth - 1 / 1.05) < 0.02, s_depth
    assert abs(s_pitch - 1.05) < 0.02, s_pitch
    assert after_depth < THRESHOLD and after_pitch < THRESHOLD, (after_depth, after_pitch)


@pytest.mark.parametrize("rig, depth_mm, truth", [("rig-depth", 21.0, 0.05), ("rig-depth-2", 21.0, 0.05),
                                                   ("rig-good", 20.0, 0.0)])
def test_geometry_scale_recovers_the_depth_error_within_its_sigma(curves: dict[str, PhaseFunctionTable], rig: str,
                                                                  depth_mm: float, truth: float) -> None:
    """The exact screen geometry (tan θ, cos³θ, slant attenuation): a 5 % deeper stated tank reads 5 % ± σ."""
    good = {"rig-a": curves["rig-a"], "rig-b": curves["rig-b"]}
    fit = geometry_scale(curves[rig], good, depth_mm=depth_mm, sigma_t=SIGMA_T)
    assert 0.001 < fit.sigma < 0.006, fit
    assert abs(fit.error - truth) < 2 * fit.sigma, (fit.error, fit.sigma)
    assert fit.chi2_per_dof < 1.0 and fit.n >= 50, fit


def test_consistency_reports_the_depth_error_with_its_sigma(curves: dict[str, PhaseFunctionTable]) -> None:
    rigs = ("rig-a", "rig-b", "rig-depth")
    geometry = {r: RigGeometry(depth_mm=21.0 if r == "rig-depth" else 20.0, sigma_t={Channel.G: SIGMA_T})
                for r in rigs}
    v = check_consistency({r: {Channel.G: curves[r]} for r in rigs}, threshold=THRESHOLD, geometry=geometry
                          ).verdicts["rig-depth"]
    assert v.flagged and v.depth_error is not None and v.depth_error_sigma is not None
    assert abs(v.depth_error - 0.05) < 2 * v.depth_error_sigma < 0.012, (v.depth_error, v.depth_error_sigma)
    assert f"depth_mm ≈ {100 * v.depth_error:.1f} ± {100 * v.depth_error_sigma:.1f} % too large" in v.reason, v.reason


def test_combination_fits_both_rigs_over_the_union(curves: dict[str, PhaseFunctionTable]) -> None:
    a, b = curves["rig-a"], curves["rig-b"]
    comb = combine_tables({"rig-a": a, "rig-b": b})
    t = comb.table
    theta = np.asarray(t.theta)
    ma, mb, m = np.asarray(a.measured), np.asarray(b.measured), np.asarray(t.measured)
    np.testing.assert_array_equal(m, ma | mb)
    assert comb.n_common == int((ma & mb).sum()) >= 20
    assert comb.theta_range == (float(theta[m][0]), float(theta[m][-1]))
    va, vb, v = np.asarray(a.values), np.asarray(b.values), np.asarray(t.values)
    sa, sb, s = np.asarray(a.sigma), np.asarray(b.sigma), np.asarray(t.sigma)
    both = ma & mb
    # on the shared angles the fit lies between the two rigs' curves (each divided by its scale) ...
    ra, rb = va[both] / comb.rig_scales["rig-a"], vb[both] / comb.rig_scales["rig-b"]
    assert np.all(v[both] >= np.minimum(ra, rb) * (1 - 1e-9)) and np.all(v[both] <= np.maximum(ra, rb) * (1 + 1e-9))
    # ... with a σ below either rig's (unless they scatter beyond their σ: the Birge ratio widens it)
    assert np.all(s[both] < np.minimum(sa, sb)[both] * max(1.0, comb.birge_ratio) * 1.0001)
    # two rigs of one geometry: the same level within their level σ
    assert all(abs(k - 1) < 0.05 for k in comb.rig_scales.values()), comb.rig_scales
    mu = np.cos(theta)
    assert abs(2 * math.pi * np.sum(0.5 * (v[1:] + v[:-1]) * (mu[:-1] - mu[1:])) - 1) < 1e-9
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(s))


def test_chi2_of_a_curve_against_itself_is_zero_and_grows_with_a_scale_error(
        curves: dict[str, PhaseFunctionTable]) -> None:
    a = curves["rig-a"]
    assert rig_chi2(a, {"copy": a}).chi2 < 1e-20
    scaled = a.model_copy(update={"values": [1.2 * v for v in a.values]})
    c2 = rig_chi2(scaled, {"rig-a": a})
    assert c2.per_dof > 1.0 and c2.dof > 20


def test_two_rigs_that_disagree_are_both_flagged(curves: dict[str, PhaseFunctionTable]) -> None:
    res = check_consistency({"rig-a": {"G": curves["rig-a"]}, "rig-depth": {"G": curves["rig-depth"]}},
                            threshold=THRESHOLD)
    assert all(v.flagged for v in res.verdicts.values())
    assert all("needed to tell which" in v.reason for v in res.verdicts.values())
    assert set(res.combined[Channel.G].rigs) == {"rig-a", "rig-depth"}


def test_refusals_name_the_problem(curves: dict[str, PhaseFunctionTable]) -> None:
    a = curves["rig-a"]
    with pytest.raises(ValueError, match="has no sigma"):
        combine_tables({"x": a.model_copy(update={"sigma": None})})
    with pytest.raises(ValueError, match="mix channels"):
        combine_tables({"x": a, "y": a.model_copy(update={"channel": Channel.R})})
    with pytest.raises(ValueError, match="threshold"):
        check_consistency({"x": {"G": a}}, threshold=0.0)
    one = check_consistency({"x": {"G": a}})
    assert not one.verdicts["x"].flagged and "only one rig" in one.verdicts["x"].reason


def test_report_json_and_self_contained_html(curves: dict[str, PhaseFunctionTable], tmp_path: Path) -> None:
    import json
    import re

    from phasecat.pipelines.campaign_report import medium_report, write_report
    from phasecat.schemas.campaign import CampaignReport, MeasurementConditions

    section, _ = medium_report(
        "hg-test", {r: {"G": curves[r]} for r in ("rig-a", "rig-b", "rig-depth")}, name="HG test medium",
        conditions=MeasurementConditions(temperature_c=20.0, dilution=50), threshold=THRESHOLD,
    )
    report = CampaignReport(campaign="test", channels=[Channel.G], chi2_threshold=THRESHOLD, media=[section])
    index, data_path = write_report(report, tmp_path / "report")
    data = json.loads(data_path.read_text(encoding="utf-8"))
    medium = data["media"][0]
    assert medium["slug"] == "hg-test"
    rigs = {r["rig"]: r for r in medium["rigs"]}
    assert set(rigs) == {"rig-a", "rig-b", "rig-depth"}
    assert rigs["rig-depth"]["flagged"] and not rigs["rig-a"]["flagged"] and not rigs["rig-b"]["flagged"]
    for r in rigs.values():
        assert {"rig", "chi2_per_dof", "flagged", "reason"} <= set(r) and r["reason"]
    assert medium["combined"]["rigs"] == ["rig-a", "rig-b"]
    table_fields = set(PhaseFunctionTable.model_fields)
    for ch in medium["combined"]["channels"]:
        assert table_fields <= set(ch)
        PhaseFunctionTable.model_validate(ch)
    page = index.read_text(encoding="utf-8")
    images = re.findall(r"<img[^>]+src='([^']+)'", page)
    assert len(images) == 2 and all(src.startswith("data:image/png;base64,") for src in images)
    assert "http://" not in page and "https://" not in page  # opens with no server, nothing fetched
    assert "rig-depth" in page and "flagged" in page
