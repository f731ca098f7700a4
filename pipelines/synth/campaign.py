"""A whole synthetic capture from a phase function and the medium's coefficients:
:func:`synthesize_campaign_frame` and its steps — check the inputs, place the beam in the frame,
build the halo, render and expose it, and record the truth (phase tables, coefficients, geometry,
calibration, sensor and noise parameters).

Lengths in mm, coefficients in mm⁻¹, exposure in s, irradiance in beam-power units per mm², sensor
values in DN.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from ..phase import phase_per_channel
from ..rawio import CHANNELS, WHITE_LEVEL_14BIT
from .frame_set import SynthFrameSet
from .halo import (
    _add_multiple_scattering,
    _model_spec,
    _screen_response,
    _screen_weight_table,
    _single_scattering_profiles,
)
from .irradiance import BeamProfile, _spot_extent_mm, render_screen, render_screen_camera
from .profiles import ProfileLike, RadialProfile, _as_profile
from .progress import SynthProgress, report
from .sensor import SensorModel, dark_frame, expose_bracket

# θ samples of the truth tables in the sidecar (the phase module's grid refined near the peak).
_TRUTH_GRID_N = 2049


@dataclass(frozen=True, eq=False)
class _Capture:
    """The checked inputs of one capture: the liquid per channel, the beam, the screen's response
    and the exposure times.  Numbers are kept as the caller gave them (the forward model and the
    truth see the same values)."""

    channels: list[str]
    models: dict[str, Any]  # phase model per channel
    specs: dict[str, str]  # their spec texts
    sigma_t: dict[str, float]  # mm⁻¹
    sigma_s: dict[str, float]  # mm⁻¹
    depth_mm: float
    power: float
    beam_radius_mm: float
    beam_profile: BeamProfile
    response_fn: Callable[[np.ndarray], np.ndarray] | None
    response_spec: str
    times: list[float]  # exposure times, s


@dataclass(frozen=True)
class _FrameGeometry:
    """How the frame sees the screen: its size, the pixel pitch, the beam centre in pixels, the
    largest screen radius any pixel sees (with a margin), and where the beam meets the screen
    (with a camera only)."""

    width: int
    height: int
    pitch_mm: float
    center_px: tuple[float, float]
    r_max_mm: float
    beam_center_mm: tuple[float, float] | None = None


def synthesize_campaign_frame(
    *,
    phase: Any,
    depth_mm: float,
    sigma_t: float | Sequence[float] | Mapping[str, float],
    sigma_s: float | Sequence[float] | Mapping[str, float],
    pixel_pitch_mm: float = 0.1,
    size: tuple[int, int] = (1200, 800),
    center_px: tuple[float, float] | None = None,
    exposures_s: Sequence[float] = (1 / 25,),
    seed: int | None = 0,
    beam_radius_mm: float = 0.5,
    beam_profile: BeamProfile = "disc",
    power: float = 1.0,
    gain: float | None = None,
    e_per_dn: float = 3.0,
    read_noise_dn: float = 2.0,
    black_level: float | Mapping[str, float] = 512,
    white_level: int = WHITE_LEVEL_14BIT,
    dark: bool = False,
    dark_current_dn_per_s: float = 0.0,
    cfa_pattern: str = "RGGB",
    profiles: Mapping[str, ProfileLike | RadialProfile] | None = None,
    profile_source: str | None = None,
    orders: Literal["single", "all", "auto"] = "single",
    ms_photons: int = 4_000_000,
    ms_seed: int = 99,
    camera_model: str = "Phasecat Synthetic 14-bit",
    rig_id: str = "synthetic",
    medium_slug: str = "synthetic",
    camera: Any | None = None,
    screen_response: Any | None = None,
    beam_center_mm: tuple[float, float] | None = None,
    progress: SynthProgress | None = None,
) -> SynthFrameSet:
    """Simulate one capture (an exposure bracket, optional dark frames) with its truth.

    Args:
        phase: a spec ("hg:0.9", "2hg:w,g1,g2", "mie:…", "table:FILE"), a phase model, or a mapping
            channel → spec/model.  A single Mie spec is evaluated per channel at 600/540/460 nm.
        depth_mm: liquid depth L, mm.
        sigma_t, sigma_s: mm⁻¹, one value or one per channel (R, G, B).
        pixel_pitch_mm: pixel size on the screen, mm.
        size: (width, height) in samples.
        center_px: beam centre (x, y), pixels; default the frame centre.
        exposures_s: exposure times, s.
        seed: fixed seed → identical frames.
        beam_radius_mm, beam_profile: the beam (disc radius or Gaussian 1/e² radius).
        power: beam power P0 (arbitrary unit; irradiance is in that unit per mm²).
        gain: DN per unit irradiance·s; None chooses it like a photographer: the halo just outside
            the spot (r = beam radius + 3 px) reaches half of full scale at the longest exposure, so
            the spot saturates there while short exposures of a bracket can record it.  Pass an
            explicit gain to compare frames of one rig (e.g. a clear-water reference).
        profiles: per channel radial halo profile (e.g. all scattering orders from the photon
            tracer) replacing the single-scattering E1(r).
        orders: without ``profiles``, which scattering orders the halo holds: ``"single"`` (the exact
            E1 only), ``"all"`` (E1 plus multiple scattering E_ms traced by the photon engine with
            ``ms_photons`` photons and ``ms_seed``), ``"auto"`` (all orders unless the tracer's
            engine choice finds multiple scattering below 1 % of single scattering).
        dark: also simulate one dark frame per exposure.
        camera: a :class:`phasecat.pipelines.calibration.PinholeCamera` seeing the screen (lens
            distortion, tilt, vignetting); replaces ``pixel_pitch_mm``, ``size`` and ``center_px``.
            The beam meets the screen at ``beam_center_mm`` (default: where the camera's axis does).
        screen_response: the diffuser's T(θ) — a callable θ → T or a spec (``1-0.3sin2``,
            ``cos:0.5``, ``table:FILE``): every scattering order reaching the screen at incidence θ is
            weighted by T(θ); the unscattered spot arrives at normal incidence (T = 1).
        progress: called with a :class:`~phasecat.pipelines.synth.progress.SynthStep` as each stage
            advances (E1 per channel, photons traced, the screen, each frame exposed).

    Returns:
        :class:`SynthFrameSet`; ``truth`` holds: ``channels``, ``phase`` (PhaseFunctionTable JSON per
        channel), ``phase_spec``, ``coefficients`` / ``medium`` (Medium JSON), ``calibration``
        (RigCalibration JSON), ``geometry`` (size, pitch, depth, ``beam_center_px``), ``beam``
        (power, radius, profile, unscattered power per channel), ``sensor``, ``exposures_s``,
        ``seed``, ``profile`` (r_mm and E per channel, for checks).
    """
    channels = list(CHANNELS)
    width, height = (int(v) for v in size)
    capture = _checked_capture(
        phase=phase, depth_mm=depth_mm, sigma_t=sigma_t, sigma_s=sigma_s, power=power, channels=channels,
        exposures_s=exposures_s, beam_radius_mm=beam_radius_mm, beam_profile=beam_profile,
        screen_response=screen_response,
    )
    geometry = _frame_geometry(width=width, height=height, pixel_pitch_mm=pixel_pitch_mm, center_px=center_px,
                               camera=camera, beam_center_mm=beam_center_mm)
    tabs, source = _halo_profiles(capture, geometry, profiles=profiles, profile_source=profile_source,
                                  orders=orders, ms_photons=ms_photons, ms_seed=ms_seed, progress=progress)
    spot = _unscattered_powers(capture)
    report(progress, "screen", 0, 1, "image")
    irradiance = _render_irradiance(tabs, capture, geometry, camera=camera, cfa_pattern=cfa_pattern, spot=spot)
    report(progress, "screen", 1, 1, "image")
    sensor = _campaign_sensor(
        tabs, capture, geometry, gain=gain, e_per_dn=e_per_dn, read_noise_dn=read_noise_dn,
        black_level=black_level, white_level=white_level, dark_current_dn_per_s=dark_current_dn_per_s,
        cfa_pattern=cfa_pattern, camera_model=camera_model,
    )
    times = capture.times
    n_frames = len(times) * (2 if dark else 1)
    report(progress, "exposures", 0, n_frames, "frame")
    frames = expose_bracket(irradiance, sensor=sensor, exposure_times_s=times, seed=seed,
                            on_frame=lambda i: report(progress, "exposures", i + 1, n_frames, "frame"))
    darks = []
    for i, t in enumerate(times if dark else []):
        darks.append(dark_frame(sensor, width=geometry.width, height=geometry.height, exposure_time_s=t, seed=seed,
                                index=i))
        report(progress, "exposures", len(times) + i + 1, n_frames, "frame")
    medium = _true_medium(capture, medium_slug=medium_slug)
    calibration = _true_calibration(capture, geometry, rig_id=rig_id, camera_model=camera_model,
                                    read_noise_dn=read_noise_dn, e_per_dn=e_per_dn, camera=camera)
    truth = _campaign_truth(capture, geometry, medium=medium, calibration=calibration, tabs=tabs, source=source,
                            spot=spot, sensor=sensor, frames=frames, seed=seed, cfa_pattern=cfa_pattern,
                            white_level=white_level, camera=camera)
    return SynthFrameSet(frames=frames, exposure_times_s=times, darks=darks, irradiance=irradiance,
                         sensor=sensor, truth=truth)


# ---------------------------------------------------------------------------
# Inputs
# ---------------------------------------------------------------------------


def _per_channel(value: float | Sequence[float] | Mapping[str, float], name: str,
                 channels: Sequence[str]) -> dict[str, float]:
    if isinstance(value, Mapping):
        missing = [c for c in channels if c not in value]
        if missing:
            raise ValueError(f"{name} has no value for channel(s) {missing}")
        out = {c: float(value[c]) for c in channels}
    elif isinstance(value, (int, float)):
        out = {c: float(value) for c in channels}
    else:
        vals = [float(v) for v in value]
        if len(vals) == 1:
            vals = vals * len(channels)
        if len(vals) != len(channels):
            raise ValueError(f"{name} needs 1 or {len(channels)} values (R,G,B), got {len(vals)}")
        out = dict(zip(channels, vals, strict=True))
    for c, v in out.items():
        if not math.isfinite(v):
            raise ValueError(f"{name}[{c!r}] must be finite, got {v!r}")
    return out


def _checked_capture(
    *,
    phase: Any,
    depth_mm: float,
    sigma_t: float | Sequence[float] | Mapping[str, float],
    sigma_s: float | Sequence[float] | Mapping[str, float],
    power: float,
    channels: list[str],
    exposures_s: Sequence[float],
    beam_radius_mm: float,
    beam_profile: BeamProfile,
    screen_response: Any | None,
) -> _Capture:
    """Check the liquid (depth in mm, coefficients in mm⁻¹ per channel, albedo ≤ 1), the beam power
    and the exposure times (s); parse the phase model of each channel and the screen's response."""
    if not (math.isfinite(depth_mm) and depth_mm > 0):
        raise ValueError(f"depth_mm must be positive, got {depth_mm!r}")
    if not (math.isfinite(power) and power > 0):
        raise ValueError(f"power must be positive, got {power!r}")
    st = _per_channel(sigma_t, "sigma_t", channels)
    ss = _per_channel(sigma_s, "sigma_s", channels)
    for c in channels:
        if st[c] < 0 or ss[c] < 0:
            raise ValueError(f"sigma_t and sigma_s must be ≥ 0 mm⁻¹, got {st[c]!r}, {ss[c]!r} for {c}")
        if ss[c] > st[c] * (1 + 1e-12):
            raise ValueError(f"sigma_s[{c!r}] = {ss[c]!r} exceeds sigma_t = {st[c]!r} mm⁻¹ (albedo > 1)")
    times = [float(t) for t in exposures_s]
    if not times:
        raise ValueError("exposures_s is empty")
    for t in times:
        if not (math.isfinite(t) and t > 0):
            raise ValueError(f"exposure times must be positive, got {t!r} s")
    models = phase_per_channel(phase, channels)
    specs = {c: _model_spec(m) for c, m in models.items()}
    response_fn, response_spec = _screen_response(screen_response)
    return _Capture(
        channels=channels, models=models, specs=specs, sigma_t=st, sigma_s=ss, depth_mm=depth_mm, power=power,
        beam_radius_mm=beam_radius_mm, beam_profile=beam_profile, response_fn=response_fn,
        response_spec=response_spec, times=times,
    )


def _frame_geometry(
    *,
    width: int,
    height: int,
    pixel_pitch_mm: float,
    center_px: tuple[float, float] | None,
    camera: Any | None,
    beam_center_mm: tuple[float, float] | None,
) -> _FrameGeometry:
    """Where the beam lands in the frame and how far out (mm) the frame sees the screen: a plain
    grid of ``pixel_pitch_mm`` centred on ``center_px`` (default the frame centre), or the pixels of
    ``camera`` with the beam at ``beam_center_mm`` (default where the camera's axis meets the screen)."""
    h = float(pixel_pitch_mm)
    if camera is None:
        cx, cy = ((width - 1) / 2.0, (height - 1) / 2.0) if center_px is None else (float(center_px[0]),
                                                                                    float(center_px[1]))
        r_max = max(math.hypot(x - cx, y - cy) for x, y in ((0, 0), (width, 0), (0, height), (width, height)))
        r_max = (r_max + 2) * h
        return _FrameGeometry(width=width, height=height, pitch_mm=h, center_px=(cx, cy), r_max_mm=r_max)
    width, height, h = int(camera.width), int(camera.height), float(camera.pitch_mm)
    bmm = camera.screen_center_mm if beam_center_mm is None else beam_center_mm
    beam_mm = (float(bmm[0]), float(bmm[1]))
    pu, pv = camera.screen_to_pixels(np.array(beam_mm[0]), np.array(beam_mm[1]))
    cx, cy = float(pu), float(pv)
    if not (-0.5 <= cx <= width - 0.5 and -0.5 <= cy <= height - 0.5):
        raise ValueError(f"beam_center_mm = {beam_mm} is outside the camera's view")
    # the frame's border pixels: the farthest screen point any pixel sees lies on one of them
    bu = np.concatenate([np.arange(width), np.arange(width), np.zeros(height), np.full(height, width - 1)])
    bv = np.concatenate([np.zeros(width), np.full(width, height - 1), np.arange(height), np.arange(height)])
    BX, BY = camera.pixels_to_screen(bu.astype(float), bv.astype(float))
    r_max = float(np.max(np.hypot(BX - beam_mm[0], BY - beam_mm[1]))) + 4 * h * 1.2
    return _FrameGeometry(width=width, height=height, pitch_mm=h, center_px=(cx, cy), r_max_mm=r_max,
                          beam_center_mm=beam_mm)


# ---------------------------------------------------------------------------
# The scene and its exposures
# ---------------------------------------------------------------------------


def _halo_profiles(
    capture: _Capture,
    geometry: _FrameGeometry,
    *,
    profiles: Mapping[str, ProfileLike | RadialProfile] | None,
    profile_source: str | None,
    orders: Literal["single", "all", "auto"],
    ms_photons: int,
    ms_seed: int,
    progress: SynthProgress | None = None,
) -> tuple[dict[str, RadialProfile], str]:
    """The halo per channel and where it came from: the given ``profiles``, or E1(r) of the forward
    model (computed once per distinct channel) plus, for ``orders`` "all" or "auto", multiple
    scattering traced with ``ms_photons`` photons from ``ms_seed``."""
    h, r_max = geometry.pitch_mm, geometry.r_max_mm
    if profiles is not None:
        tabs: dict[str, RadialProfile] = {}
        for c in capture.channels:
            if c not in profiles:
                raise ValueError(f"profiles has no entry for channel {c!r}")
            tabs[c] = _as_profile(profiles[c], r_min=1e-3 * h, r_max=r_max, name=f"profiles[{c!r}]")
        return tabs, profile_source or "given"
    beam_radius_mm = capture.beam_radius_mm
    # a finite beam: E1 is flat inside the beam, so the grid starts well inside it
    r_min = beam_radius_mm / 50 if beam_radius_mm > 0 else 1e-3 * h
    tabs = _single_scattering_profiles(
        channels=capture.channels, models=capture.models, specs=capture.specs, sigma_t=capture.sigma_t,
        sigma_s=capture.sigma_s, depth_mm=capture.depth_mm, power=capture.power, beam_radius_mm=beam_radius_mm,
        screen_response=capture.response_fn, r_min=r_min, r_max=r_max, progress=progress,
    )
    if orders not in ("single", "all", "auto"):
        raise ValueError(f"orders = {orders!r} must be 'single', 'all' or 'auto'")
    if orders == "single":
        return tabs, "single_scattering"
    response_fn = capture.response_fn
    return _add_multiple_scattering(
        tabs, models=capture.models, sigma_t=capture.sigma_t, sigma_s=capture.sigma_s, depth_mm=capture.depth_mm,
        power=capture.power, beam_radius_mm=beam_radius_mm, beam_profile=capture.beam_profile,
        r_min=r_min, r_max=r_max, pitch_mm=h, engine="mc" if orders == "all" else "auto", photons=ms_photons,
        seed=ms_seed, screen_weights=None if response_fn is None else _screen_weight_table(response_fn),
        progress=progress,
    )


def _unscattered_powers(capture: _Capture) -> dict[str, float]:
    """Per channel, the unscattered beam power reaching the screen, P0·e^{−σt L}."""
    from .. import forward

    return {
        c: float(forward.unscattered_power(depth_mm=capture.depth_mm, sigma_t=capture.sigma_t[c],
                                           power=capture.power))
        for c in capture.channels
    }


def _render_irradiance(
    tabs: Mapping[str, RadialProfile],
    capture: _Capture,
    geometry: _FrameGeometry,
    *,
    camera: Any | None,
    cfa_pattern: str,
    spot: Mapping[str, float],
) -> np.ndarray:
    """The ideal irradiance per CFA sample (power/mm²): the halo and the spot, on a plain pixel grid
    or through ``camera``."""
    if camera is not None:
        assert geometry.beam_center_mm is not None  # set with every camera
        return render_screen_camera(
            tabs, camera=camera, beam_center_mm=geometry.beam_center_mm, cfa_pattern=cfa_pattern, spot_power=spot,
            beam_radius_mm=capture.beam_radius_mm, beam_profile=capture.beam_profile,
        )
    return render_screen(
        tabs, width=geometry.width, height=geometry.height, pixel_pitch_mm=geometry.pitch_mm,
        center_px=geometry.center_px, cfa_pattern=cfa_pattern, spot_power=spot,
        beam_radius_mm=capture.beam_radius_mm, beam_profile=capture.beam_profile,
    )


def _campaign_sensor(
    tabs: Mapping[str, RadialProfile],
    capture: _Capture,
    geometry: _FrameGeometry,
    *,
    gain: float | None,
    e_per_dn: float,
    read_noise_dn: float,
    black_level: float | Mapping[str, float],
    white_level: int,
    dark_current_dn_per_s: float,
    cfa_pattern: str,
    camera_model: str,
) -> SensorModel:
    """The sensor of the capture.  Without a ``gain`` (DN per unit irradiance·s) it is chosen like a
    photographer would: the halo just outside the spot (3 px beyond it) reaches half of full scale at
    the longest exposure."""
    probe = SensorModel(black_level=black_level, white_level=white_level, cfa_pattern=cfa_pattern)
    full_scale = white_level - max(probe.black_levels().values())
    r_ref = _spot_extent_mm(capture.beam_radius_mm, capture.beam_profile) + 3 * geometry.pitch_mm
    halo_ref = max(float(tabs[c](np.array([r_ref]), 0.0)[0]) for c in capture.channels)
    if gain is None:
        if not halo_ref > 0:
            raise ValueError("cannot choose a gain: the halo is zero at the reference radius; pass gain")
        gain = 0.5 * full_scale / (halo_ref * max(capture.times))
    return SensorModel(
        gain=gain, e_per_dn=e_per_dn, read_noise_dn=read_noise_dn, black_level=black_level,
        white_level=white_level, dark_current_dn_per_s=dark_current_dn_per_s, cfa_pattern=cfa_pattern,
        camera_model=camera_model,
    )


# ---------------------------------------------------------------------------
# The truth
# ---------------------------------------------------------------------------


def _truth_table(model: Any, channel: str, spec_text: str) -> dict[str, Any]:
    """The truth as a PhaseFunctionTable (JSON dict) on a grid refined near the forward peak."""
    from phasecat import schemas

    from .. import phase as phase_mod

    g = float(model.mean_cosine())
    theta = np.asarray(phase_mod.grid_for(model, _TRUTH_GRID_N), dtype=np.float64)
    values = np.asarray(model.pdf(theta), dtype=np.float64)
    table = schemas.PhaseFunctionTable(
        channel=schemas.Channel(channel),
        theta=theta.tolist(),
        values=values.tolist(),
        measured=[True] * theta.size,
        g=g,
        provenance=schemas.Provenance(source="synthetic-truth", method=spec_text,
                                      parameters={"spec": spec_text}),
    )
    return table.model_dump(mode="json")


def _true_medium(capture: _Capture, *, medium_slug: str) -> Any:
    """The liquid as a ``schemas.Medium``."""
    from phasecat import schemas

    return schemas.Medium(
        slug=medium_slug, name=f"synthetic medium ({', '.join(sorted(set(capture.specs.values())))})",
        coefficients={schemas.Channel(c): schemas.ChannelCoefficients(sigma_t=capture.sigma_t[c],
                                                                      sigma_s=capture.sigma_s[c])
                      for c in capture.channels},
    )


def _true_calibration(
    capture: _Capture,
    geometry: _FrameGeometry,
    *,
    rig_id: str,
    camera_model: str,
    read_noise_dn: float,
    e_per_dn: float,
    camera: Any | None,
) -> Any:
    """The rig's true calibration as a ``schemas.RigCalibration``, with the camera's exact mapping
    and the screen's response T(θ) (θ from 0 to π/2 in 91 steps) when the capture has them."""
    from phasecat import schemas

    calibration = schemas.RigCalibration(
        rig_id=rig_id, depth_mm=capture.depth_mm, pixel_pitch_mm=geometry.pitch_mm,
        beam_radius_mm=capture.beam_radius_mm, camera_model=camera_model, beam_center_px=geometry.center_px,
        read_noise_dn=read_noise_dn, gain_e_per_dn=e_per_dn,
    )
    response_fn = capture.response_fn
    if camera is None and response_fn is None:
        return calibration
    update: dict[str, Any] = {}
    if camera is not None:
        mapping = camera.as_mapping()
        update.update(mapping=mapping, pixel_pitch_mm=mapping.pitch_center_mm)
    if response_fn is not None:
        th = np.linspace(0.0, math.pi / 2, 91)
        update["screen_response"] = schemas.ScreenResponse(
            theta=th.tolist(), values=np.asarray(response_fn(th), float).tolist(), sigma=[0.0] * th.size,
            theta_min=0.0, theta_max=math.pi / 2, model=f"truth:{capture.response_spec}",
        )
    return calibration.model_copy(update=update)


def _campaign_truth(
    capture: _Capture,
    geometry: _FrameGeometry,
    *,
    medium: Any,
    calibration: Any,
    tabs: Mapping[str, RadialProfile],
    source: str,
    spot: Mapping[str, float],
    sensor: SensorModel,
    frames: Sequence[np.ndarray],
    seed: int | None,
    cfa_pattern: str,
    white_level: int,
    camera: Any | None,
) -> dict[str, Any]:
    """The JSON-serialisable truth of a capture (its keys: :func:`synthesize_campaign_frame`); the halo
    ``profile`` is sampled at 256 radii from a tenth of a pixel to the frame's largest radius."""
    channels, models, specs = capture.channels, capture.models, capture.specs
    h, (cx, cy) = geometry.pitch_mm, geometry.center_px
    r_probe = np.geomspace(max(h / 10, 1e-3), geometry.r_max_mm, 256)
    truth: dict[str, Any] = {
        "kind": "phasecat-synthetic-truth",
        "version": 1,
        "channels": channels,
        "normalization": "unit_sphere",
        "phase_spec": specs,
        "phase": {c: _truth_table(models[c], c, specs[c]) for c in channels},
        "coefficients": {c: {"sigma_t": capture.sigma_t[c], "sigma_s": capture.sigma_s[c]} for c in channels},
        "medium": medium.model_dump(mode="json"),
        "calibration": calibration.model_dump(mode="json"),
        "geometry": {
            "width": geometry.width, "height": geometry.height, "pixel_pitch_mm": h,
            "depth_mm": float(capture.depth_mm), "beam_center_px": [cx, cy],
            "pixel_convention": "pixel centres at integer (x = column, y = row) coordinates",
            "cfa_pattern": cfa_pattern,
        },
        "beam": {
            "power": float(capture.power), "radius_mm": float(capture.beam_radius_mm),
            "profile": capture.beam_profile, "unscattered_power": spot,
        },
        "sensor": {**sensor.to_dict(), "gain_unit": "DN per (power/mm²·s)", "e_per_dn_unit": "e-/DN"},
        "exposures_s": capture.times,
        "seed": seed,
        "profile": {
            "source": source,
            "r_mm": r_probe.tolist(),
            "irradiance": {c: tabs[c](r_probe, 0.0).tolist() for c in channels},
            "unit": "power/mm² (per the beam's power unit)",
        },
        "saturated_fraction": [float(np.mean(f >= white_level)) for f in frames],
    }
    if camera is not None:
        assert geometry.beam_center_mm is not None  # set with every camera
        truth["camera"] = camera.to_dict()
        truth["geometry"]["beam_center_mm"] = list(geometry.beam_center_mm)
        truth["geometry"]["pixel_pitch_mm_nominal"] = float(camera.pitch_mm)
    if capture.response_fn is not None:
        truth["screen_response"] = {"spec": capture.response_spec}
    return truth
