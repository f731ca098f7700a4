"""The campaign report shows each rig's calibration: mapping residual and the screen response T(θ)."""

from __future__ import annotations

import json

import numpy as np

from phasecat.pipelines.campaign_report import rig_summary, write_report
from phasecat.schemas import Channel, RigCalibration
from phasecat.schemas.campaign import CampaignReport
from phasecat.schemas.records import ScreenResponse


def test_report_lists_each_rigs_mapping_and_screen_response(tmp_path) -> None:
    theta = np.radians(np.linspace(0, 70, 36))
    response = ScreenResponse(theta=theta.tolist(), values=(1 - 0.3 * np.sin(theta) ** 2).tolist(),
                              sigma=[0.002] * theta.size, theta_min=np.radians(4.6), theta_max=np.radians(54.7))
    calibrated = RigCalibration(rig_id="rig-a", depth_mm=10, pixel_pitch_mm=0.08, screen_response=response)
    nominal = RigCalibration(rig_id="rig-b", depth_mm=50, pixel_pitch_mm=0.1)
    report = CampaignReport(campaign="c", channels=[Channel.G], chi2_threshold=2.0,
                            rigs=[rig_summary(calibrated), rig_summary(nominal)])
    index, data = write_report(report, tmp_path)
    page = index.read_text()
    assert "<h2 id='rigs'>Rigs</h2>" in page
    assert "polynomial_sin2, 5–55°" in page and "none (T = 1 assumed)" in page
    assert "nominal pitch (uncalibrated)" in page
    assert "alt='screen response per rig' src='data:image/png;base64," in page
    saved = json.loads(data.read_text())
    assert [r["rig"] for r in saved["rigs"]] == ["rig-a", "rig-b"]
    assert saved["rigs"][0]["screen_response"]["values"][0] == 1.0 and saved["rigs"][1]["screen_response"] is None
