"""The demo's synthetic campaign: three media photographed on three rigs, one rig mis-calibrated.

:func:`synthesise_campaign` writes, under ``DIR``:

* ``campaign.yaml`` — the manifest (media with their conditions and coefficients, rigs, captures);
* ``rigs/rig-a.yaml``, ``rigs/rig-c.yaml`` — calibration files (rig-b's calibration is inline);
* ``frames/<rig>/<medium>/`` — one DNG exposure bracket and its dark frames per (medium, rig), plus the
  truth sidecar ``<medium>.json``.

The media: a milk-like Mie suspension, and apple-juice-like and wine-like media with a two-lobe
Henyey–Greenstein phase function per channel.  rig-c's calibration file states a depth 5 % larger than
the depth its frames were simulated with — the inter-rig consistency check must single it out.

Apple juice's blue coefficients as printed in the paper's coefficient figure, σs = 0.041 mm⁻¹ and
σt = 0.015 mm⁻¹, are impossible (σs ≤ σt); the manifest refuses them.  Apple juice is amber — it absorbs
blue — so the two numbers are read as transposed: σt = 0.041, σs = 0.015.  The manifest says so in the
medium's notes and in a comment next to the values.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from phasecat.schemas import CHANNELS


@dataclass(frozen=True)
class CampaignMediumSpec:
    slug: str
    name: str
    phase: dict[str, str]                # channel → phase spec (the truth)
    sigma_t: tuple[float, float, float]  # mm⁻¹, R, G, B
    sigma_s: tuple[float, float, float]
    conditions: dict[str, Any]
    description: str
    coefficient_comment: str = ""


MEDIA: tuple[CampaignMediumSpec, ...] = (
    CampaignMediumSpec(
        slug="milk-diluted",
        name="Whole milk, diluted 1:400",
        # Fat globules: log-normal diameters around 1 µm, relative index 1.46/1.33.
        phase={c: "mie:d=1.0um,m=1.098,sigma=0.35,nsizes=24" for c in CHANNELS},
        sigma_t=(0.0040, 0.0046, 0.0054),
        sigma_s=(0.0039, 0.0045, 0.0053),
        conditions={"temperature_c": 21.5, "dilution": 400, "base": "whole milk, 3.5 % fat"},
        description="Milk-like Mie suspension (log-normal fat globules, d ≈ 1 µm, m = 1.098)",
    ),
    CampaignMediumSpec(
        slug="apple-juice-diluted",
        name="Apple juice, diluted 1:20",
        phase={"R": "2hg:0.92,0.88,-0.25", "G": "2hg:0.90,0.85,-0.3", "B": "2hg:0.88,0.80,-0.3"},
        sigma_t=(0.0110, 0.0140, 0.0410),
        sigma_s=(0.0095, 0.0110, 0.0150),
        conditions={
            "temperature_c": 20.0, "dilution": 20, "base": "clear apple juice",
            "notes": "Blue coefficients corrected: as printed, sigma_s = 0.041 exceeds sigma_t = 0.015 (albedo 2.7, "
                     "impossible). Apple juice absorbs blue, so the two values are taken as transposed: "
                     "sigma_t = 0.041, sigma_s = 0.015 mm^-1.",
        },
        description="Apple-juice-like medium: two-lobe Henyey–Greenstein per channel, strongly absorbing in blue",
        coefficient_comment="# B corrected: printed sigma_s 0.041 > sigma_t 0.015 is impossible; values transposed",
    ),
    CampaignMediumSpec(
        slug="wine-diluted",
        name="Red wine, diluted 1:10",
        phase={"R": "2hg:0.90,0.80,-0.2", "G": "2hg:0.88,0.75,-0.25", "B": "2hg:0.85,0.70,-0.25"},
        sigma_t=(0.0120, 0.0300, 0.0260),
        sigma_s=(0.0080, 0.0060, 0.0050),
        conditions={"temperature_c": 18.0, "dilution": 10, "base": "red wine (Merlot)"},
        description="Wine-like medium: weakly scattering, absorbing in green and blue",
    ),
)


@dataclass(frozen=True)
class CampaignRigSpec:
    rig_id: str
    depth_mm: float                  # the true depth the frames are simulated with
    pixel_pitch_mm: float
    size: tuple[int, int]
    calibration_depth_mm: float      # the depth its calibration states
    inline: bool = False

    @property
    def miscalibrated(self) -> bool:
        return abs(self.calibration_depth_mm / self.depth_mm - 1.0) > 1e-9


RIGS: tuple[CampaignRigSpec, ...] = (
    CampaignRigSpec("rig-a", depth_mm=30.0, pixel_pitch_mm=0.15, size=(560, 420), calibration_depth_mm=30.0),
    CampaignRigSpec("rig-b", depth_mm=30.0, pixel_pitch_mm=0.15, size=(560, 420), calibration_depth_mm=30.0,
                    inline=True),
    # Mis-calibrated: its calibration file says 31.5 mm, the tank holds 30 mm of liquid.
    CampaignRigSpec("rig-c", depth_mm=30.0, pixel_pitch_mm=0.15, size=(560, 420), calibration_depth_mm=31.5),
)

#: The shortest exposure records the spot unsaturated, the longest the faint halo at large angles.
EXPOSURES_S = (1 / 4000, 1 / 125, 1 / 8)

CAMPAIGN = "demo-campaign"


def truth_models(medium: CampaignMediumSpec) -> dict[str, Any]:
    from phasecat.pipelines.phase import phase_per_channel

    return phase_per_channel(medium.phase, channels=list(medium.phase), name=f"{medium.slug} phase")


def _calibration_yaml(rig: CampaignRigSpec) -> str:
    return (f"# {rig.rig_id}: liquid depth and pixel pitch on the screen (mm)\n"
            f"rig_id: {rig.rig_id}\ndepth_mm: {rig.calibration_depth_mm}\npixel_pitch_mm: {rig.pixel_pitch_mm}\n"
            f"beam_radius_mm: 0.5\ncamera_model: Phasecat Synthetic 14-bit\nread_noise_dn: 2.0\ngain_e_per_dn: 3.0\n")


def manifest_yaml(media: tuple[CampaignMediumSpec, ...] = MEDIA, rigs: tuple[CampaignRigSpec, ...] = RIGS) -> str:
    """The manifest text (hand-written layout, so that the correction comment stays next to its value)."""
    lines = [f"campaign: {CAMPAIGN}",
             "description: Synthetic demo campaign, three media on three rigs (rig-c's depth is wrong by 5 %)",
             "channels: [R, G, B]", "media:"]
    for m in media:
        lines += [f"  - slug: {m.slug}", f"    name: {m.name!r}".replace("'", '"'),
                  f"    description: \"{m.description}\"", "    tags: [demo, synthetic]", "    conditions:"]
        for k, v in m.conditions.items():
            lines.append(f"      {k}: {v!r}".replace("'", '"') if isinstance(v, str) else f"      {k}: {v}")
        lines += ["    coefficients:   # mm⁻¹, R, G, B",
                  f"      sigma_t: [{', '.join(f'{v:.4f}' for v in m.sigma_t)}]"
                  + (f"   {m.coefficient_comment}" if m.coefficient_comment else ""),
                  f"      sigma_s: [{', '.join(f'{v:.4f}' for v in m.sigma_s)}]"]
    lines.append("rigs:")
    for r in rigs:
        if r.inline:
            lines.append(f"  - {{id: {r.rig_id}, calibration: {{depth_mm: {r.calibration_depth_mm}, "
                         f"pixel_pitch_mm: {r.pixel_pitch_mm}, beam_radius_mm: 0.5, read_noise_dn: 2.0, "
                         f"gain_e_per_dn: 3.0}}}}")
        else:
            lines.append(f"  - {{id: {r.rig_id}, calibration: rigs/{r.rig_id}.yaml}}")
    lines += ["extraction: {method: inverse, ms_correction: auto}", "captures:"]
    for m in media:
        for r in rigs:
            lines.append(f"  - {{medium: {m.slug}, rig: {r.rig_id}, frames: \"frames/{r.rig_id}/{m.slug}/"
                         f"{m.slug}_e*.dng\", dark: \"frames/{r.rig_id}/{m.slug}/{m.slug}_dark_e*.dng\"}}")
    return "\n".join(lines) + "\n"


def synthesise_campaign(
    out: str | Path,
    *,
    seed: int = 7,
    media: tuple[CampaignMediumSpec, ...] = MEDIA,
    rigs: tuple[CampaignRigSpec, ...] = RIGS,
    log: Callable[[str], None] = print,
) -> Path:
    """Write the campaign's frames, calibrations and manifest under ``out``; return the manifest path.

    Each (medium, rig) capture has its own noise; the rigs that share a geometry share one simulated
    irradiance (the slow part), so every capture differs only in its noise and its beam position.
    """
    from phasecat.pipelines.synth import expose_bracket, synthesize_campaign_frame, write_frame_set

    out = Path(out)
    (out / "rigs").mkdir(parents=True, exist_ok=True)
    for r in rigs:
        if not r.inline:
            (out / "rigs" / f"{r.rig_id}.yaml").write_text(_calibration_yaml(r), encoding="utf-8")
    for k, m in enumerate(media):
        simulated: dict[tuple[float, float, tuple[int, int]], Any] = {}
        for j, r in enumerate(rigs):
            t0 = time.perf_counter()
            geometry = (r.depth_mm, r.pixel_pitch_mm, r.size)
            frame_set = synthesize_campaign_frame(
                phase=m.phase, depth_mm=r.depth_mm, sigma_t=m.sigma_t, sigma_s=m.sigma_s,
                pixel_pitch_mm=r.pixel_pitch_mm, size=r.size,
                # off-centre, sub-pixel, different per capture: extraction must find the beam itself
                center_px=(r.size[0] / 2 - 9.3 + 7 * k + 3 * j, r.size[1] / 2 + 6.6 - 5 * k + 2 * j),
                exposures_s=EXPOSURES_S, seed=seed + 10 * k + j, dark=True, rig_id=r.rig_id,
                medium_slug=m.slug, orders="auto", ms_photons=2_000_000,
            ) if geometry not in simulated else _re_expose(simulated[geometry], seed + 10 * k + j, expose_bracket)
            simulated.setdefault(geometry, frame_set)
            files = write_frame_set(out / "frames" / r.rig_id / m.slug / f"{m.slug}.dng", frame_set)
            log(f"  synthesised {m.slug} on {r.rig_id}: {len(files.frames)} exposures + "
                f"{len(files.darks)} darks in {time.perf_counter() - t0:.1f} s")
    path = out / "campaign.yaml"
    path.write_text(manifest_yaml(media, rigs), encoding="utf-8")
    return path


def _re_expose(base: Any, seed: int, expose_bracket: Callable[..., Any]) -> Any:
    """The same simulated screen photographed again with fresh noise (frames and darks)."""
    import dataclasses

    from phasecat.pipelines.synth import dark_frame

    frames = expose_bracket(base.irradiance, sensor=base.sensor, exposure_times_s=base.exposure_times_s, seed=seed)
    height, width = base.irradiance.shape
    darks = [dark_frame(base.sensor, width=width, height=height, exposure_time_s=t, seed=seed, index=i)
             for i, t in enumerate(base.exposure_times_s)]
    truth = dict(base.truth)
    truth["seed"] = seed
    return dataclasses.replace(base, frames=frames, darks=darks if base.darks else [], truth=truth)


__all__ = ["CAMPAIGN", "EXPOSURES_S", "MEDIA", "RIGS", "CampaignMediumSpec", "CampaignRigSpec", "manifest_yaml",
           "synthesise_campaign", "truth_models"]
