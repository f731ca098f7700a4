"""The halo a liquid throws on the screen, per colour channel: the phase model of each channel,
the exact single-scattering E1(r) of the forward model tabulated as a :class:`RadialProfile`,
multiple scattering E_ms(r) from the photon tracer, and the diffuser's response T(θ).

Lengths in mm, coefficients in mm⁻¹, irradiance in beam-power units per mm².
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal

import numpy as np

from .irradiance import BeamProfile
from .profiles import RadialProfile
from .progress import SynthProgress, report


def _model_spec(model: Any) -> str:
    try:
        return str(model.spec())
    except Exception:  # noqa: BLE001 - a model without a round-trip spec is still usable
        return str(getattr(model, "name", type(model).__name__))


def _single_scattering_profiles(
    *,
    channels: Sequence[str],
    models: Mapping[str, Any],
    specs: Mapping[str, str],
    sigma_t: Mapping[str, float],
    sigma_s: Mapping[str, float],
    depth_mm: float,
    power: float,
    beam_radius_mm: float,
    screen_response: Callable[[np.ndarray], np.ndarray] | None,
    r_min: float,
    r_max: float,
    progress: SynthProgress | None = None,
) -> dict[str, RadialProfile]:
    """E1(r), the exact single-scattering halo of the forward model, per channel, tabulated from
    ``r_min`` to ``r_max`` (mm) for a beam of ``power`` and radius ``beam_radius_mm`` (mm) through
    ``depth_mm`` of liquid (coefficients in mm⁻¹), weighted by the diffuser's ``screen_response``."""
    from .. import forward

    tabs: dict[str, RadialProfile] = {}
    cache: dict[tuple[str, float, float], RadialProfile] = {}

    def key_of(c: str) -> tuple[str, float, float]:
        # Channels with the same model and coefficients share one E1 evaluation.
        return (specs[c] if hasattr(models[c], "spec") else f"id:{id(models[c])}", sigma_t[c], sigma_s[c])

    distinct = len({key_of(c) for c in channels})
    report(progress, "single scattering", 0, distinct, "channel")
    for c in channels:
        key = key_of(c)
        if key not in cache:
            model, sig_t, sig_s = models[c], sigma_t[c], sigma_s[c]

            def e1(r: np.ndarray, model: Any = model, sig_t: float = sig_t, sig_s: float = sig_s) -> np.ndarray:
                return np.asarray(
                    forward.single_scattering_irradiance(
                        r, phase=model, depth_mm=depth_mm, sigma_t=sig_t, sigma_s=sig_s,
                        power=power, beam_radius_mm=beam_radius_mm, screen_response=screen_response,
                    ),
                    dtype=np.float64,
                )

            cache[key] = RadialProfile.from_callable(
                e1, r_min=r_min, r_max=r_max,
                breakpoints=[beam_radius_mm] if beam_radius_mm > 0 else [],
                finite_at_zero=beam_radius_mm > 0, name=f"E1[{c!r}]",
            )
            report(progress, "single scattering", len(cache), distinct, "channel")
        tabs[c] = cache[key]
    return tabs

def _add_multiple_scattering(
    tabs: dict[str, RadialProfile],
    *,
    models: Mapping[str, Any],
    sigma_t: Mapping[str, float],
    sigma_s: Mapping[str, float],
    depth_mm: float,
    power: float,
    beam_radius_mm: float,
    beam_profile: BeamProfile,
    r_min: float,
    r_max: float,
    pitch_mm: float,
    engine: Literal["mc", "auto"],
    photons: int,
    seed: int,
    screen_weights: tuple[float, ...] | None = None,
    progress: SynthProgress | None = None,
) -> tuple[dict[str, RadialProfile], str]:
    """E1 (exact, already in ``tabs``) + E_ms traced by the photon engine, per channel.

    Only orders ≥ 2 come from Monte Carlo: the exact E1 keeps the steep centre noise-free, and E_ms is
    broad, so a running mean over neighbouring annuli removes the tracer's noise without bias.
    Channels with identical media are traced once (the engine shares them).
    """
    from ..photon import Beam, Medium, SlabScene, choose_engine, simulate
    from ..photon.tally import smooth_radial

    beam = (
        Beam("pencil", 0.0) if beam_radius_mm <= 0
        else Beam("tophat" if beam_profile == "disc" else "gaussian", beam_radius_mm)
    )
    # Tally well past the frame's corner: the running mean is one-sided in the last bins, and a falling
    # E_ms would be biased high there.
    r_tally = 1.5 * r_max
    bins = int(min(6000, max(50, math.ceil(r_tally / max(pitch_mm, 0.05)))))
    scene = SlabScene(
        depth_mm=depth_mm,
        media=tuple(Medium(channel=c, sigma_t=sigma_t[c], sigma_s=sigma_s[c], phase=models[c]) for c in tabs),
        beam=beam, r_max_mm=r_tally, bins=bins, screen_response=screen_weights,
    )
    chosen, reason = choose_engine(scene, engine)
    if chosen != "mc":
        return tabs, f"single_scattering ({reason})"
    total = photons * len({m.key() for m in scene.media})  # identical media are traced once
    traced = [0]

    def photons_traced(n: int) -> None:
        traced[0] += n
        report(progress, "multiple scattering", min(traced[0], total), total, "photon")

    report(progress, "multiple scattering", 0, total, "photon")
    out = simulate(scene, photons=photons, seed=seed, engine="mc",
                   progress=photons_traced if progress is not None else None)
    report(progress, "multiple scattering", total, total, "photon")
    new: dict[str, RadialProfile] = {}
    for ch in out.channels:
        e_ms, _ = smooth_radial(ch.radial[2], ch.radial_stderr[2])
        centres = 0.5 * (ch.r_edges_mm[1:] + ch.r_edges_mm[:-1])
        single = tabs[ch.channel]

        def halo(r: np.ndarray, single: RadialProfile = single, centres: np.ndarray = centres,
                 e_ms: np.ndarray = power * e_ms) -> np.ndarray:
            r = np.asarray(r, dtype=np.float64)
            return np.asarray(single(r, 0.0)) + np.interp(r, centres, e_ms)

        new[ch.channel] = RadialProfile.from_callable(
            halo, r_min=r_min, r_max=r_max, breakpoints=[beam_radius_mm] if beam_radius_mm > 0 else [],
            finite_at_zero=beam_radius_mm > 0, name=f"E1+E_ms[{ch.channel!r}]",
        )
    return new, f"single_scattering+monte_carlo_ms ({out.photons} photons, seed {seed}; {reason})"


def _screen_response(spec: Any) -> tuple[Callable[[np.ndarray], np.ndarray] | None, str]:
    if spec is None:
        return None, "none"
    if callable(spec):
        return spec, str(getattr(spec, "__name__", "callable"))
    from ..calibration.response import parse_screen_response

    fn, text = parse_screen_response(str(spec))
    return (None, text) if text == "none" else (fn, text)


def _screen_weight_table(fn: Callable[[np.ndarray], np.ndarray]) -> tuple[float, ...]:
    from ..calibration.response import screen_weight_table

    return screen_weight_table(fn)
