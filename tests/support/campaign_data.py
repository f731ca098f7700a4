"""A small synthetic campaign for the service tests: one medium, three rigs, rig-c's depth 5 % wrong.

One simulated screen (HG g = 0.8, σt·L = 0.4), re-exposed with fresh noise per rig, written as DNG
brackets with the sidecar the capture-agent groups by; channel G only, 400 × 300 samples: each
extraction takes about a second.  ``darks`` gives a rig dark frames (one per exposure of the bracket and
one more: the agent subtracts the one matching the longest exposure and leaves the others out).
"""

from __future__ import annotations

import json
from pathlib import Path

from phasecat.pipelines.rawio import write_dng
from phasecat.pipelines.synth import dark_frame, expose, synthesize_campaign_frame

RIGS = ("rig-a", "rig-b", "rig-c")
EXPOSURES = (1 / 100, 1 / 25)
DARK_EXPOSURES = (1 / 100, 1 / 25, 1 / 10)


def write_campaign(root: Path, *, campaign: str = "svc-campaign", sets_per_rig: int = 1, seed: int = 0,
                   rigs: tuple[str, ...] = RIGS, darks: tuple[str, ...] = ()) -> Path:
    base = synthesize_campaign_frame(phase="hg:0.8", depth_mm=20.0, sigma_t=0.02, sigma_s=0.018, pixel_pitch_mm=0.2,
                                     size=(400, 300), exposures_s=EXPOSURES, seed=seed)
    cal = dict(base.truth["calibration"])
    sensor = base.sensor
    for k, rig in enumerate(rigs):
        for j in range(sets_per_rig):
            d = root / "frames" / rig / f"set{j}"
            d.mkdir(parents=True, exist_ok=True)
            entries = []
            for i, t in enumerate(EXPOSURES):
                name = f"hg_{rig}_{j}_e{i}.dng"
                cfa = expose(base.irradiance, sensor=sensor, exposure_time_s=t, rng=1000 * (k + 1) + 10 * j + i + seed)
                write_dng(d / name, cfa, cfa_pattern=sensor.cfa_pattern, black_level=sensor.black_levels(),
                          white_level=sensor.white_level, exposure_time_s=t)
                entries.append({"file": name, "exposure_time_s": t, "role": "signal"})
            dark_entries = []
            for i, t in enumerate(DARK_EXPOSURES if rig in darks else ()):
                name = f"hg_{rig}_{j}_dark_e{i}.dng"
                cfa = dark_frame(sensor, width=base.irradiance.shape[1], height=base.irradiance.shape[0],
                                 exposure_time_s=t, seed=seed + 100 * (k + 1) + j, index=i)
                write_dng(d / name, cfa, cfa_pattern=sensor.cfa_pattern, black_level=sensor.black_levels(),
                          white_level=sensor.white_level, exposure_time_s=t)
                dark_entries.append({"file": name, "exposure_time_s": t, "role": "dark"})
            (d / f"hg_{rig}_{j}.json").write_text(json.dumps({"frames": entries, "darks": dark_entries}),
                                                  encoding="utf-8")
    rig_lines = []
    for rig in rigs:
        depth = cal["depth_mm"] * (1.05 if rig == "rig-c" else 1.0)
        rig_lines.append(f"  - {{id: {rig}, calibration: {{depth_mm: {depth}, pixel_pitch_mm: {cal['pixel_pitch_mm']}, "
                    f"beam_radius_mm: {cal['beam_radius_mm']}, read_noise_dn: 2.0, gain_e_per_dn: 3.0}}}}")
    text = "\n".join([
        f"campaign: {campaign}", "channels: [G]", "media:",
        "  - slug: hg-test", "    name: HG test medium",
        "    conditions: {temperature_c: 20.5, dilution: 50, base: water, camera: synthetic 14-bit}",
        "    coefficients: {sigma_t: [0.02], sigma_s: [0.018]}",
        "rigs:", *rig_lines, "captures:",
        *[f"  - {{medium: hg-test, rig: {rig}, frames: \"frames/{rig}/*/*_[0-9]_e?.dng\""
          + (f", dark: \"frames/{rig}/*/*_dark_e?.dng\"" if rig in darks else "") + "}" for rig in rigs],
    ]) + "\n"
    path = root / "campaign.yaml"
    path.write_text(text, encoding="utf-8")
    return path
