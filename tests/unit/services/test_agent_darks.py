"""Several darks in one frame set: the extraction subtracts one dark from every exposure, so the agent
sends the dark of the bracket's longest exposure (else the nearest), says which it used and which not,
and ``campaign validate`` says so before anything runs."""

from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path

import pytest

from phasecat.schemas import ExtractionOptions, RigCalibration
from phasecat.services.agent.outbox import OutboxFrame, OutboxSet
from phasecat.services.agent.publisher import build_messages


def _frame(i: int, name: str, role: str, t: float | None) -> OutboxFrame:
    return OutboxFrame(id=i, path=f"/r/{name}", filename=name, sha256=f"{i:064x}", size_bytes=10, set_key="r/s",
                       role=role, exposure_time_s=t, captured_at=0.0, state="stored", object_key=None, uploads=1,
                       attempts=0, last_error=None)


def _dark_of(signals: list[float | None], darks: list[tuple[str, float | None]]) -> str | None:
    frames = [_frame(i, f"s_e{i}.dng", "signal", t) for i, t in enumerate(signals)]
    frames += [_frame(10 + i, name, "dark", t) for i, (name, t) in enumerate(darks)]
    s = OutboxSet(set_key="r/s", frame_set_id="c:r/s:x", state="closed", expected=None, created_at=0.0,
                  last_frame_at=0.0, attempts=0, last_error=None)
    _, request = build_messages(s, frames, rig_id="rig-a", campaign="c", medium="m1",
                                calibration=RigCalibration(rig_id="rig-a", depth_mm=20.0, pixel_pitch_mm=0.2),
                                coefficients=None, options=ExtractionOptions(), publish=False, agent_id=None)
    return request.dark_frame.filename if request.dark_frame else None


def test_the_dark_of_the_longest_exposure_is_used_and_the_others_named(caplog: pytest.LogCaptureFixture) -> None:
    darks = [("d_e0.dng", 0.01), ("d_e1.dng", 0.04), ("d_e2.dng", 0.1)]
    with caplog.at_level(logging.WARNING, logger="phasecat.services.agent.publisher"):
        assert _dark_of([0.01, 0.04], darks) == "d_e1.dng", "the 1/25 s bracket's dark, not the longest dark"
    (line,) = [r.getMessage() for r in caplog.records]
    assert "3 dark frames" in line and "d_e1.dng (0.04 s)" in line and "longest exposure (0.04 s)" in line, line
    assert "not used: d_e0.dng (0.01 s), d_e2.dng (0.1 s)" in line, line


def test_without_a_matching_exposure_the_nearest_is_used_and_without_exposures_the_last() -> None:
    assert _dark_of([0.01, 0.04], [("a.dng", 0.01), ("b.dng", 0.1)]) == "b.dng"  # |ln 2.5| < |ln 0.25|
    assert _dark_of([None, None], [("a.dng", None), ("b.dng", None)]) == "b.dng"
    assert _dark_of([0.01], [("only.dng", 0.5)]) == "only.dng", "a single dark is always used"


def test_campaign_validate_says_what_happens_to_several_darks(tmp_path: Path) -> None:
    (tmp_path / "f").mkdir()
    for name in ("s_e0.dng", "s_e1.dng", "s_dark_e0.dng", "s_dark_e1.dng", "s_dark_e2.dng"):
        (tmp_path / "f" / name).write_bytes(b"x")
    (tmp_path / "c.yaml").write_text(
        "campaign: c\nchannels: [G]\nmedia: [{slug: m1, name: one}]\n"
        "rigs: [{id: rig-a, calibration: {depth_mm: 20, pixel_pitch_mm: 0.2}}]\n"
        "captures: [{medium: m1, rig: rig-a, frames: 'f/s_e*.dng', dark: 'f/s_dark_e*.dng'}]\n", encoding="utf-8")
    out = subprocess.run([sys.executable, "-m", "phasecat.services.cli", "campaign", "validate", str(tmp_path / "c.yaml")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert ("note: captures[0] (m1 on rig-a): 3 darks; an extraction subtracts one dark from every exposure of a "
            "frame set — the dark of the set's longest exposure") in out.stdout, out.stdout
