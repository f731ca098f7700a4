"""Campaigns for the fault rig: two rigs, small synthetic DNG brackets, extractions that take well under a second.

One simulated screen (HG g = 0.8, σt·L = 0.4) per process, re-exposed with fresh noise for every frame,
so every fault's campaign has its own frames (own content keys: nothing is found already stored from an
earlier fault) and the same physics.  Channel G only, 160 × 120 pixels, multiple-scattering correction off.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

RIGS = ("rig-a", "rig-b")
EXPOSURES = (1 / 100, 1 / 25)
SIZE = (160, 120)


@cache
def _base() -> Any:
    from phasecat.pipelines.synth import synthesize_campaign_frame

    return synthesize_campaign_frame(phase="hg:0.8", depth_mm=20.0, sigma_t=0.02, sigma_s=0.018, pixel_pitch_mm=0.2,
                                     size=SIZE, exposures_s=EXPOSURES, seed=0)


@dataclass
class ChaosCampaign:
    campaign: str
    medium: str
    manifest: Path
    frames: dict[str, str]  # sha256 → path of every frame written
    sets: int


def write_campaign(root: Path, *, campaign: str, sets: int, seed: int) -> ChaosCampaign:
    """``sets`` frame sets (half per rig, at least one each) under ``root``, and ``root/campaign.yaml``."""
    from phasecat.pipelines.rawio import write_dng
    from phasecat.pipelines.synth import expose

    base = _base()
    cal = dict(base.truth["calibration"])
    sensor = base.sensor
    medium = campaign
    frames: dict[str, str] = {}
    per_rig = {rig: sets // len(RIGS) + (1 if k < sets % len(RIGS) else 0) for k, rig in enumerate(RIGS)}
    for k, rig in enumerate(RIGS):
        for j in range(per_rig[rig]):
            d = root / "frames" / rig / f"set{j:03d}"
            d.mkdir(parents=True, exist_ok=True)
            entries = []
            for i, t in enumerate(EXPOSURES):
                name = f"{campaign}_{rig}_{j:03d}_e{i}.dng"
                rng = seed * 1_000_003 + 10_007 * k + 13 * j + i
                cfa = expose(base.irradiance, sensor=sensor, exposure_time_s=t, rng=rng)
                write_dng(d / name, cfa, cfa_pattern=sensor.cfa_pattern, black_level=sensor.black_levels(),
                          white_level=sensor.white_level, exposure_time_s=t)
                frames[hashlib.sha256((d / name).read_bytes()).hexdigest()] = str(d / name)
                entries.append({"file": name, "exposure_time_s": t, "role": "signal"})
            (d / f"{campaign}_{rig}_{j:03d}.json").write_text(json.dumps({"frames": entries, "darks": []}),
                                                              encoding="utf-8")
    rigs = [f"  - {{id: {rig}, calibration: {{depth_mm: {cal['depth_mm']}, pixel_pitch_mm: {cal['pixel_pitch_mm']}, "
            f"beam_radius_mm: {cal['beam_radius_mm']}, read_noise_dn: 2.0, gain_e_per_dn: 3.0}}}}" for rig in RIGS]
    text = "\n".join([
        f"campaign: {campaign}", "channels: [G]", "media:",
        f"  - slug: {medium}", f"    name: fault rig medium ({campaign})",
        "    coefficients: {sigma_t: [0.02], sigma_s: [0.018]}",
        "rigs:", *rigs, "captures:",
        *[f"  - {{medium: {medium}, rig: {rig}, frames: \"frames/{rig}/*/*.dng\"}}" for rig in RIGS],
        "extraction: {method: inverse, ms_correction: 'off'}",
    ]) + "\n"
    manifest = root / "campaign.yaml"
    manifest.write_text(text, encoding="utf-8")
    return ChaosCampaign(campaign=campaign, medium=medium, manifest=manifest, frames=frames, sets=sets)
