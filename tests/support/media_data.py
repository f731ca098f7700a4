"""Two media on one rig, and a real small filesystem (tmpfs) to fill: the fixtures of the outbox tests.

m1 is HG g = 0.77, m2 HG g = 0.60, both photographed on rig-c as a two-exposure DNG bracket with the
sidecar the capture-agent groups by (400 × 300 samples, channel G: about a second per extraction).
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from phasecat.pipelines.rawio import write_dng
from phasecat.pipelines.synth import expose, synthesize_campaign_frame

EXPOSURES = (1 / 100, 1 / 25)
MEDIA = {"m1": 0.77, "m2": 0.60}
RIG = "rig-c"


def write_two_media(root: Path, *, campaign: str = "two-media", darks: int = 0) -> Path:
    """``root/campaign.yaml`` and its frames: captures [m1 on rig-c, m2 on rig-c], in that order."""
    cal: dict[str, float] = {}
    for k, (slug, g) in enumerate(MEDIA.items()):
        base = synthesize_campaign_frame(phase=f"hg:{g}", depth_mm=20.0, sigma_t=0.02, sigma_s=0.018,
                                         pixel_pitch_mm=0.2, size=(400, 300), exposures_s=EXPOSURES, seed=k)
        cal = dict(base.truth["calibration"])
        sensor = base.sensor
        d = root / "frames" / slug / RIG
        d.mkdir(parents=True, exist_ok=True)
        entries = []
        for i, t in enumerate(EXPOSURES):
            name = f"{slug}_e{i}.dng"
            cfa = expose(base.irradiance, sensor=sensor, exposure_time_s=t, rng=100 * (k + 1) + i)
            write_dng(d / name, cfa, cfa_pattern=sensor.cfa_pattern, black_level=sensor.black_levels(),
                      white_level=sensor.white_level, exposure_time_s=t)
            entries.append({"file": name, "exposure_time_s": t, "role": "signal"})
        (d / f"{slug}.json").write_text(json.dumps({"frames": entries, "darks": []}), encoding="utf-8")
    media = []
    for slug in MEDIA:
        media += [f"  - slug: {slug}", f"    name: medium {slug}", "    conditions: {temperature_c: 20.0}",
                  "    coefficients: {sigma_t: [0.02], sigma_s: [0.018]}"]
    text = "\n".join([
        f"campaign: {campaign}", "channels: [G]", "media:", *media, "rigs:",
        f"  - {{id: {RIG}, calibration: {{depth_mm: {cal['depth_mm']}, pixel_pitch_mm: {cal['pixel_pitch_mm']}, "
        f"beam_radius_mm: {cal['beam_radius_mm']}, read_noise_dn: 2.0, gain_e_per_dn: 3.0}}}}",
        "captures:", *[f"  - {{medium: {slug}, rig: {RIG}, frames: \"frames/{slug}/{RIG}/*.dng\"}}" for slug in MEDIA],
    ]) + "\n"
    path = root / "campaign.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def frames_of(root: Path, slug: str) -> set[str]:
    """sha256 of every frame file of ``slug``."""
    import hashlib

    return {hashlib.sha256(p.read_bytes()).hexdigest() for p in (root / "frames" / slug).rglob("*.dng")}


def can_mount() -> bool:
    return os.geteuid() == 0 and subprocess.run(["which", "mount"], capture_output=True).returncode == 0


@contextmanager
def small_disk(where: Path, size: str) -> Iterator[Path]:
    """A tmpfs of ``size`` mounted at ``where`` (root only), unmounted afterwards however the block ends."""
    where.mkdir(parents=True, exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], check=True,
                   capture_output=True)
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False, capture_output=True)


def fill(disk: Path) -> Path:
    """Fill ``disk`` to its last byte with one file (removed to "grow" the disk again); returns the file."""
    filler = disk / f"filler-{uuid.uuid4().hex[:8]}"
    with open(filler, "wb", buffering=0) as fh:
        for chunk in (1 << 20, 1 << 12, 1):
            block = b"\0" * chunk
            try:
                while True:
                    fh.write(block)
            except OSError as exc:
                if exc.errno != errno.ENOSPC:
                    raise
    return filler
