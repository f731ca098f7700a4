"""phasecat.services.embedded.run_embedded_campaign — the entry point ``make demo`` uses."""

from __future__ import annotations

from pathlib import Path

import pytest

from phasecat.schemas import ExtractionOptions
from phasecat.services.embedded import run_embedded_campaign, summarise
from phasecat.testing.frames import FrameFactory

pytestmark = [pytest.mark.integration]


def test_embedded_campaigns_return_their_own_sets(tmp_path: Path, frame_factory: FrameFactory) -> None:
    for i in range(2):
        frame_factory.write_set(tmp_path / "frames" / "milk", f"m{i}", seed=70 + i)
    frame_factory.write_set(tmp_path / "frames" / "juice", "j0", seed=80)
    frame_factory.write_set(tmp_path / "frames" / "juice", "j1", seed=81, corrupt=True)
    common = dict(rig_id="rig-1", campaign="demo", calibration=frame_factory.calibration(),
                  options=ExtractionOptions(method="exact"), data_dir=tmp_path / "data", publish="off",
                  timeout_s=120)
    milk = run_embedded_campaign(tmp_path / "frames" / "milk", medium="milk", **common)  # type: ignore[arg-type]
    assert [s.state for s in milk.sets] == ["done", "done"]
    assert all(s.result is not None and s.result.medium == "milk" for s in milk.sets)
    juice = run_embedded_campaign(tmp_path / "frames" / "juice", medium="juice", **common)  # type: ignore[arg-type]
    assert sorted(s.state for s in juice.sets) == ["done", "failed"], "only this folder's sets, failures reported"
    bad = juice.failed[0]
    assert bad.result is None and bad.reason and "j1_e0.dng" in bad.reason
    assert summarise(juice)["done"] == 1
