"""Builders for the dense-medium tests and bench: all-orders synthetic captures and the shape-error
metrics of the multiple-scattering correction (no tests here)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from phasecat.pipelines import synth
from phasecat.pipelines.photon import SlabScene, simulate
from phasecat.pipelines.photon.paths import PathSample, trace_paths
from phasecat.schemas import Channel, ChannelCoefficients, ExtractionResult, RigCalibration
from phasecat.testing.captures import Capture

#: Angles over which the shape error is judged (degrees).
SHAPE_RANGE_DEG = (5.0, 60.0)


def assert_within_mc_noise(z: np.ndarray, what: Any = None) -> None:
    """Pulls z = (a − b) / combined standard error of two independent Monte Carlo tallies: finite,
    every one within 4.5, and χ²/bin = mean z² below 1.6."""
    assert np.all(np.isfinite(z)), what
    assert np.max(np.abs(z)) < 4.5, (what, np.round(z, 2))
    assert np.mean(z**2) < 1.6, (what, np.round(z, 2))


def paths_against_kernel(sc: SlabScene, *, forced: bool = False) -> tuple[PathSample, np.ndarray, Any]:
    """Recorded paths of ``sc`` (float64 reference tracer, 300 000 photons, seed 3; ``forced``: every
    photon forced to a second scattering) checked against the OpenCL kernel's order-≥2 annulus tally
    (float32, 3 000 000 independent photons, seed 11) with :func:`assert_within_mc_noise`; returns the
    paths, their E_ms per annulus and the kernel's channel result."""
    ps = trace_paths(sc, sc.media[0], photons=300_000, seed=3, forced=forced)
    e, se = ps.irradiance()
    ref = simulate(sc, photons=3_000_000, seed=11, engine="mc").channels[0]
    assert_within_mc_noise((e - ref.radial[2]) / np.hypot(se, ref.radial_stderr[2]))
    return ps, e, ref


def dense_capture(
    directory: Path, *, phase: str, tau: float, albedo: float, depth_mm: float = 50.0, pitch_mm: float = 0.25,
    size: tuple[int, int] = (800, 600), seed: int = 5, ms_photons: int = 4_000_000, name: str = "frame",
    exposures: tuple[float, ...] = (1 / 25,), ms_seed: int = 99,
) -> Capture:
    """A capture whose halo holds every scattering order (exact E1 + the tracer's E_ms, ``ms_photons``
    photons with seed ``ms_seed``); with the defaults a 200 mm × 150 mm screen at L = 50 mm (corners at
    θ ≈ 68°).

    The frame's E_ms is one Monte Carlo realisation, a noise a real frame does not have and the
    extraction cannot see.  With 4 M photons (Mie 1 µm, σt·L = 2, albedo 1, 6.85 mm annuli) its standard
    error is 6 % of E1 at 32°, 16 % at 42° and 39 % at 49°, so a fit's outcome at large σt·L depends on
    the realisation (and with it on the CPU: AVX2 and AVX-512 round the tracer's float32 differently)."""
    st = tau / depth_mm
    ss = albedo * st
    w, h = size
    fs = synth.synthesize_campaign_frame(
        phase=phase, depth_mm=depth_mm, sigma_t=st, sigma_s=ss, pixel_pitch_mm=pitch_mm, size=size,
        center_px=(0.5 * w + 0.3, 0.5 * h - 0.2), exposures_s=exposures, seed=seed, beam_radius_mm=0.5,
        orders="all", ms_photons=ms_photons, ms_seed=ms_seed,
    )
    written = synth.write_frame_set(directory / f"{name}.dng", fs)
    cal = RigCalibration(rig_id="test", depth_mm=depth_mm, pixel_pitch_mm=pitch_mm, beam_radius_mm=0.5,
                         read_noise_dn=2.0, gain_e_per_dn=3.0)
    coef = {Channel(c): ChannelCoefficients(sigma_t=st, sigma_s=ss) for c in "RGB"}
    return Capture(list(written.frames), written.sidecar, fs.truth, cal, coef)


def shape_errors(result: ExtractionResult, capture: Capture, channel: str,
                 range_deg: tuple[float, float] = SHAPE_RANGE_DEG) -> dict[str, Any]:
    """Per measured angle in ``range_deg``: |α·p/p_true − 1| with the best scale α (least squares),
    and the z-score (p − p_true)/σ of the normalised curve."""
    t = result.table(channel)
    th = t.theta_array()
    m = np.asarray(t.measured, bool)
    deg = np.degrees(th)
    use = m & (deg >= range_deg[0]) & (deg <= range_deg[1])
    truth = capture.truth_model(channel).pdf(th)
    v = t.values_array()
    s = np.asarray(t.sigma, float)
    q = v[use] / truth[use]
    alpha = float(np.sum(q) / np.sum(q * q)) if q.size else math.nan
    err = np.abs(alpha * q - 1.0)
    z = (v[m] - truth[m]) / np.maximum(s[m], 1e-300)
    return {
        "n": int(use.sum()),
        "median": float(np.median(err)) if err.size else math.nan,
        "p90": float(np.percentile(err, 90)) if err.size else math.nan,
        "coverage3": float(np.mean(np.abs(z) <= 3.0)) if z.size else math.nan,
        "theta_max_deg": float(deg[m][-1]) if m.any() else math.nan,
        "min_measured": float(v[m].min()) if m.any() else math.nan,
        "finite": bool(np.all(np.isfinite(v)) and np.all(np.isfinite(s))),
    }
