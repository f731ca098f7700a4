"""Small synthetic frame sets for the pipeline tests: one simulated irradiance, many noisy brackets.

Simulating the screen is the slow part (≈1.5 s); each further set only
re-exposes it with its own noise seed (≈25 ms), so every set has distinct
bytes (distinct content-addressed keys and result keys) but the same physics.
Files appear atomically (written under a temporary name, then renamed), with a
manifest in the format of :func:`phasecat.pipelines.synth.write_frame_set`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from phasecat.pipelines.rawio import write_dng
from phasecat.pipelines.synth import SynthFrameSet, expose, synthesize_campaign_frame
from phasecat.schemas import RigCalibration

SIZE = (400, 300)
EXPOSURES = (1 / 100, 1 / 25)


@dataclass
class WrittenSet:
    name: str
    frames: list[Path]
    manifest: Path


class FrameFactory:
    def __init__(self) -> None:
        self.base: SynthFrameSet = synthesize_campaign_frame(
            phase="hg:0.8", depth_mm=20.0, sigma_t=0.02, sigma_s=0.018, pixel_pitch_mm=0.2, size=SIZE,
            exposures_s=EXPOSURES, seed=0,
        )

    def calibration(self, rig_id: str = "rig-1") -> RigCalibration:
        data = dict(self.base.truth["calibration"])
        data["rig_id"] = rig_id
        return RigCalibration.model_validate(data)

    def write_calibration(self, path: Path, rig_id: str = "rig-1") -> Path:
        path.write_text(self.calibration(rig_id).model_dump_json(), encoding="utf-8")
        return path

    def write_set(self, directory: Path, name: str, seed: int, *, corrupt: bool = False) -> WrittenSet:
        directory.mkdir(parents=True, exist_ok=True)
        sensor = self.base.sensor
        files = [f"{name}_e{i}.dng" for i in range(len(EXPOSURES))]
        manifest = directory / f"{name}.json"
        entries = [{"file": f, "exposure_time_s": t, "role": "signal"} for f, t in zip(files, EXPOSURES, strict=True)]
        tmp = manifest.with_suffix(".json.tmp")
        tmp.write_text(json.dumps({"frames": entries, "darks": []}), encoding="utf-8")
        os.replace(tmp, manifest)
        paths = []
        for i, (fname, t) in enumerate(zip(files, EXPOSURES, strict=True)):
            final = directory / fname
            part = directory / (fname + ".part")
            if corrupt and i == 0:
                # a RAW file cut off after its header: what a full card or a pulled cable leaves behind
                cfa = expose(self.base.irradiance, sensor=sensor, exposure_time_s=t, rng=seed * 7 + i)
                write_dng(part, cfa, cfa_pattern=sensor.cfa_pattern, black_level=sensor.black_levels(),
                          white_level=sensor.white_level, exposure_time_s=t)
                data = part.read_bytes()
                part.write_bytes(data[: len(data) // 8])
            else:
                cfa = expose(self.base.irradiance, sensor=sensor, exposure_time_s=t, rng=seed * 7 + i)
                write_dng(part, cfa, cfa_pattern=sensor.cfa_pattern, black_level=sensor.black_levels(),
                          white_level=sensor.white_level, exposure_time_s=t)
            os.replace(part, final)
            paths.append(final)
        return WrittenSet(name=name, frames=paths, manifest=manifest)
