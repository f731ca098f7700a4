"""Shared builders for the extraction tests: synthetic DNG captures with known truth (no tests here)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from phasecat.pipelines import synth
from phasecat.pipelines.phase import TabulatedPhase
from phasecat.schemas import Channel, ChannelCoefficients, ExtractionResult, RigCalibration


@dataclass
class Capture:
    frames: list[Path]
    sidecar: Path
    truth: dict[str, Any]
    calibration: RigCalibration
    coefficients: dict[Channel, ChannelCoefficients]

    def truth_model(self, channel: str) -> TabulatedPhase:
        t = self.truth["phase"][channel]
        return TabulatedPhase(t["theta"], t["values"])


def make_capture(
    directory: Path,
    *,
    phase: str,
    tau: float,
    albedo: float = 0.9,
    depth_mm: float = 50.0,
    pitch_mm: float = 0.1,
    size: tuple[int, int] = (800, 600),
    center: tuple[float, float] = (452.3, 268.6),
    exposures: Sequence[float] = (1 / 25,),
    seed: int = 3,
    beam_radius_mm: float = 0.5,
    profiles: dict[str, Any] | None = None,
    gain: float | None = None,
    name: str = "frame",
) -> Capture:
    """Synthesise one capture with the synth module and write it as DNG (read back through LibRaw)."""
    st = tau / depth_mm
    ss = albedo * st
    fs = synth.synthesize_campaign_frame(
        phase=phase, depth_mm=depth_mm, sigma_t=st, sigma_s=ss, pixel_pitch_mm=pitch_mm, size=size,
        center_px=center, exposures_s=tuple(exposures), seed=seed, beam_radius_mm=beam_radius_mm,
        profiles=profiles, gain=gain,
    )
    written = synth.write_frame_set(directory / f"{name}.dng", fs)
    cal = RigCalibration(rig_id="test", depth_mm=depth_mm, pixel_pitch_mm=pitch_mm, beam_radius_mm=beam_radius_mm,
                         read_noise_dn=2.0, gain_e_per_dn=3.0)
    coef = {Channel(c): ChannelCoefficients(sigma_t=st, sigma_s=ss) for c in "RGB"}
    return Capture(list(written.frames), written.sidecar, fs.truth, cal, coef)


def all_orders_profile(
    *, phase: Any, depth_mm: float, sigma_t: float, sigma_s: float, beam_radius_mm: float, r_max_mm: float,
    photons: int = 20_000_000, seed: int = 99,
) -> Any:
    """Screen halo of every scattering order: exact E1 (forward model) + E_ms from the photon tracer
    (a different seed from the extraction's own simulations), as a callable r_mm → E for synth."""
    from phasecat.pipelines import forward
    from phasecat.pipelines.photon import Beam, Medium, SlabScene, simulate
    from phasecat.pipelines.photon.tally import smooth_radial

    scene = SlabScene(
        depth_mm=depth_mm, media=(Medium(channel="G", sigma_t=sigma_t, sigma_s=sigma_s, phase=phase),),
        beam=Beam("tophat", beam_radius_mm), r_max_mm=r_max_mm, bins=int(r_max_mm / 0.25),
    )
    ch = simulate(scene, photons=photons, seed=seed, engine="mc").channels[0]
    e_ms, _ = smooth_radial(np.asarray(ch.radial[2]), np.asarray(ch.radial_stderr[2]))
    centres = 0.5 * (ch.r_edges_mm[1:] + ch.r_edges_mm[:-1])

    def profile(r: np.ndarray) -> np.ndarray:
        r = np.asarray(r, float)
        e1 = forward.single_scattering_irradiance(
            r, phase=phase, depth_mm=depth_mm, sigma_t=sigma_t, sigma_s=sigma_s, beam_radius_mm=beam_radius_mm
        )
        return np.asarray(e1) + np.interp(r, centres, e_ms)

    return profile


def errors(result: ExtractionResult, capture: Capture, channel: str) -> dict[str, np.ndarray]:
    """Relative error and z-score of a channel's table against the truth, measured samples only."""
    t = result.table(channel)
    th = t.theta_array()
    m = np.asarray(t.measured, bool)
    truth = capture.truth_model(channel).pdf(th)
    v = t.values_array()
    s = np.asarray(t.sigma, float)
    return {
        "theta": th[m],
        "rel": (v[m] - truth[m]) / truth[m],
        "z": (v[m] - truth[m]) / np.maximum(s[m], 1e-300),
        "theta_max_deg": np.array(math.degrees(th[m][-1])),
    }


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a))))
