"""The preview driver: :func:`render_preview` (a medium in a scene, to a noise target, denoised, as PNG)
and :func:`render_backdrop` (a scene without its liquid).

A preview checks its arguments, reads the medium's channels (:mod:`.media`), groups them into renders,
builds each group's Mitsuba scene (:mod:`.scenes`), renders passes until the samples or the noise target
are reached (:mod:`.passes`), denoises (:mod:`.denoise`) and encodes the PNGs (:mod:`.images`).
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from .concentration import concentration_from_conditions
from .denoise import _AOVS, AOV_SAMPLES, denoise_image, denoiser_available, guide_buffers
from .depth import depth_budget
from .images import encode_png
from .media import (
    PhaseGroup,
    _Channel,
    _delta_m,
    _depth_warnings,
    _group,
    _medium_dict,
    _parse_media,
    _phase_group,
)
from .passes import _pass_seed, _PassLoop, _split_samples
from .scenes import SCENE_RADIUS_MM, SCENES, _scene_dict
from .variant import _mi, renderer_name, variant_notes

#: the longest path ``max_depth="auto"`` may choose
AUTO_MAX_DEPTH = 1024


@dataclass(frozen=True)
class RenderOutput:
    """A rendered preview."""

    image: NDArray[np.float32]  #: HxWx3 linear radiance, as rendered (noisy; the light box's bright squares are 1)
    png: bytes  #: sRGB 8-bit PNG of the preview: the denoised image when there is one, else ``image``
    rel_noise: float | None  #: the chosen noise metric (None with a single pass)
    noise_metric: str
    mean_rel_noise: float | None  #: relative standard error of the image mean
    pixel_rel_noise: float | None  #: rms pixel standard error / image mean
    samples: int  #: samples per pixel used
    passes: int
    seconds: float
    renderer: str
    scene: str
    groups: tuple[PhaseGroup, ...]
    notes: tuple[str, ...]
    converged: bool | None  #: target_rel_noise reached (None without a target)
    history: tuple[tuple[int, float], ...]  #: (samples, rel_noise) after each check
    variant: str = ""  #: Mitsuba variant that rendered it (``llvm_ad_rgb`` or ``scalar_rgb``)
    denoised: NDArray[np.float32] | None = None  #: HxWx3 linear, Open Image Denoise applied (None: not denoised)
    png_noisy: bytes = b""  #: sRGB PNG of ``image`` (the same bytes as ``png`` when not denoised)
    denoise_seconds: float | None = None  #: guide render + denoiser, wall s (included in ``seconds``)
    concentration: float = 1.0  #: factor applied to the given σt, σs (concentration × density_scale)
    max_depth: int = 0  #: longest path rendered (the energy budget's with ``max_depth="auto"``)

    @property
    def preview(self) -> NDArray[np.float32]:
        """The image to show: denoised when available."""
        return self.image if self.denoised is None else self.denoised


def _check_int(name: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name} = {value!r} must be an integer")
    if not lo <= int(value) <= hi:
        raise ValueError(f"{name} = {value!r} must lie in [{lo}, {hi}]")
    return int(value)


def _checked_arguments(
    scene: str,
    *,
    width: Any,
    height: Any,
    samples: Any,
    seed: Any,
    max_depth: Any,
    rr_depth: Any,
    channel_grouping: str,
    noise_metric: str,
    target_rel_noise: float | None,
    max_samples: Any,
    ior: float,
    density_scale: float,
    time_budget_s: float | None,
    exposure: float,
) -> tuple[int, int, int, int, int | Literal["auto"], int | None, int]:
    """Check :func:`render_preview`'s arguments; (width, height, samples, seed, max_depth, rr_depth, cap),
    cap being the samples per pixel an adaptive render may spend; max_depth may stay ``"auto"``."""
    if scene not in SCENES:
        raise ValueError(f"scene = {scene!r} is not one of {list(SCENES)}")
    width = _check_int("width", width, 1, 8192)
    height = _check_int("height", height, 1, 8192)
    samples = _check_int("samples", samples, 1, 1 << 20)
    seed = _check_int("seed", seed, 0, 2**63 - 1)
    if max_depth != "auto":
        max_depth = _check_int("max_depth", max_depth, 1, 100_000)
    if rr_depth is not None:
        rr_depth = _check_int("rr_depth", rr_depth, 1, 100_000)
    if channel_grouping not in ("identical", "phase"):
        raise ValueError(f"channel_grouping = {channel_grouping!r} must be 'identical' or 'phase'")
    if noise_metric not in ("pixel", "mean"):
        raise ValueError(f"noise_metric = {noise_metric!r} must be 'pixel' or 'mean'")
    if target_rel_noise is not None:
        tr = float(target_rel_noise)
        if not (math.isfinite(tr) and tr > 0):
            raise ValueError(f"target_rel_noise = {target_rel_noise!r} must be a positive number")
    cap = min(64 * samples, 65536) if max_samples is None else _check_int("max_samples", max_samples, 1, 1 << 24)
    for nm, v in (("ior", ior), ("density_scale", density_scale)):
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ValueError(f"{nm} = {v!r} must be a positive number")
    if time_budget_s is not None and not (isinstance(time_budget_s, int | float) and time_budget_s > 0):
        raise ValueError(f"time_budget_s = {time_budget_s!r} must be a positive number of seconds")
    if not math.isfinite(float(exposure)):
        raise ValueError(f"exposure = {exposure!r} must be finite")
    return width, height, samples, seed, max_depth, rr_depth, cap


def _concentration_factor(concentration: float | None, conditions: Any, notes: list[str]) -> float:
    """The factor on the given σt, σs: ``concentration``, else the dilution the ``conditions`` state, else 1."""
    if concentration is None:
        concentration = concentration_from_conditions(conditions)
        if concentration is not None and concentration != 1.0:
            notes.append(
                f"σt, σs × {concentration:g}: the liquid at its own concentration (measured diluted 1:{concentration:g})"
            )
    elif isinstance(concentration, bool) or not isinstance(concentration, int | float) or not (
        math.isfinite(concentration) and concentration > 0
    ):
        raise ValueError(f"concentration = {concentration!r} must be a positive number (the dilution factor)")
    return 1.0 if concentration is None else float(concentration)


def _path_depth(channels: list[_Channel], max_depth: int | Literal["auto"], *, scene: str, tolerance: float,
                rr_depth: int | None, notes: list[str]) -> int:
    """``max_depth`` as given (with a note where walks outgrow it), or the energy budget's for ``"auto"``."""
    if max_depth != "auto":
        notes += _depth_warnings(channels, SCENE_RADIUS_MM[scene], int(max_depth))
        return int(max_depth)
    budget = depth_budget(
        {c.name: (c.sigma_t, c.sigma_s if c.tab is not None else 0.0, c.tab.g_model if c.tab else 0.0)
         for c in channels},
        radius_mm=SCENE_RADIUS_MM[scene], tolerance=tolerance, max_depth=AUTO_MAX_DEPTH,
    )
    worst = max(budget.truncated.values(), default=0.0)
    notes.append(f"max_depth {budget.max_depth} from the energy budget: at most {worst:.2g} of the light in the "
                 f"liquid lost to cut paths (scatterings needed: "
                 + ", ".join(f"{k} {v}" for k, v in budget.scatterings.items()) + ")"
                 + ("; capped: the liquid needs longer paths" if budget.capped else ""))
    if rr_depth is not None and rr_depth > budget.max_depth:
        notes.append(f"rr_depth {rr_depth} is past max_depth {budget.max_depth}: no Russian roulette")
    return budget.max_depth


def _resolve_denoise(denoise: bool | None, notes: list[str]) -> bool:
    """Whether to denoise: as asked (True needs ``pyoidn``), or, asked nothing, when ``pyoidn`` is installed."""
    if denoise is None:
        denoise = denoiser_available()
        if not denoise:
            notes.append("pyoidn is not installed: the preview is not denoised")
    elif denoise and not denoiser_available():
        raise ValueError("denoise = True needs Intel Open Image Denoise: pip install pyoidn")
    return denoise


def _load_scenes(
    mi: Any,
    scene: str,
    groups: list[list[_Channel]],
    *,
    width: int,
    height: int,
    ior: float,
    max_depth: int,
    spp_pass: int,
    rr_depth: int | None,
    denoise: bool,
    notes: list[str],
) -> tuple[list[Any], list[PhaseGroup], Any]:
    """Each group's Mitsuba scene and what the preview reports of it; the guides' scene (None unless ``denoise``).

    The glass's meshes are written to a temporary folder, which Mitsuba has read once the scenes are loaded.
    """
    scenes = []
    infos = []
    aov_scene: Any = None
    with tempfile.TemporaryDirectory(prefix="phasecat-render-") as tmp:
        for members in groups:
            grp, tab, f = _delta_m(members, notes)
            medium, st, ss = _medium_dict(grp, None if tab is None else tab.values)
            d = _scene_dict(
                mi, scene, width=width, height=height, medium=medium, ior=ior,
                max_depth=max_depth, spp=spp_pass, mesh_dir=Path(tmp), rr_depth=rr_depth,
            )
            scenes.append(mi.load_dict(d))
            if denoise and aov_scene is None:
                # the guides see surfaces only: any group's scene gives the same albedo and normals
                aov_scene = mi.load_dict({**d, "integrator": {"type": "aov", "aovs": _AOVS}})
            infos.append(_phase_group(grp, tab, f, st, ss))
    return scenes, infos, aov_scene


def _denoise_preview(
    mi: Any,
    aov_scene: Any,
    image: NDArray[np.float32],
    *,
    seed: int,
    infos: list[PhaseGroup],
    progress: Callable[[str, int, int], None] | None,
    notes: list[str],
) -> tuple[NDArray[np.float32], float]:
    """``image`` denoised, guided by an albedo/normal render of ``aov_scene``, and the wall seconds it took."""
    if progress is not None:
        progress("denoise", 0, 1)
    td = time.perf_counter()
    aov = np.asarray(mi.render(aov_scene, seed=_pass_seed(seed, 1 << 20), spp=AOV_SAMPLES), dtype=np.float64)
    albedo, normal = guide_buffers(aov[..., -6:])
    denoised = denoise_image(np.maximum(image, 0.0), albedo=albedo, normal=normal)
    if len(infos) == 1 and len(infos[0].channels) == 3:
        # one grey render: the filter's small chroma shifts are artefacts, keep the image grey
        denoised[...] = denoised.mean(axis=2, keepdims=True)
    denoise_s = time.perf_counter() - td
    notes.append("denoised with Intel Open Image Denoise (albedo and normal guides); the noise figures are the "
                 "noisy image's, which the result keeps")
    if progress is not None:
        progress("denoise", 1, 1)
    return denoised, denoise_s


def _png_text(
    renderer: str,
    *,
    scene: str,
    samples: int,
    rel_noise: float | None,
    noise_metric: str,
    channels: list[_Channel],
    infos: list[PhaseGroup],
    variant: Any,
    concentration: float,
    denoised: bool,
) -> dict[str, str]:
    """The PNG's text chunks: the renderer, and what was rendered as JSON (σt, σs in mm⁻¹)."""
    return {
        "Software": renderer,
        "Description": json.dumps(
            {
                "scene": scene,
                "samples": samples,
                "rel_noise": None if rel_noise is None else round(float(rel_noise or 0.0), 6),
                "noise_metric": noise_metric,
                "channels": {
                    c.name: {"sigma_t": c.sigma_t, "sigma_s": c.sigma_s} for c in channels
                },
                "groups": [list(g.channels) for g in infos],
                "variant": variant,
                "concentration": concentration,
                "denoised": denoised,
            },
            sort_keys=True,
        ),
    }


def render_preview(
    media: Mapping[Any, Any],
    *,
    scene: Literal["tank", "sphere", "glass"] | str = "tank",
    width: int = 512,
    height: int = 512,
    samples: int = 64,
    seed: int = 0,
    target_rel_noise: float | None = None,
    max_samples: int | None = None,
    noise_metric: Literal["pixel", "mean"] = "pixel",
    ior: float = 1.33,
    density_scale: float = 1.0,
    exposure: float = 0.0,
    max_depth: int | Literal["auto"] = 1024,
    rr_depth: int | None = None,
    phase_tolerance: float = 1e-3,
    channel_grouping: Literal["identical", "phase"] = "identical",
    time_budget_s: float | None = None,
    depth_tolerance: float = 0.01,
    concentration: float | None = None,
    conditions: Any = None,
    denoise: bool | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> RenderOutput:
    """Render a preview of a homogeneous medium with its per-channel phase functions.

    ``media``: channel (``"R"``, ``"G"``, ``"B"`` or ``schemas.Channel``) → (phase, σt, σs) with σ in mm⁻¹
    and phase a model of :mod:`phasecat.pipelines.phase`, a ``schemas.PhaseFunctionTable`` or a mapping with
    ``theta``/``values``; all three channels are required.  ``samples``: samples per pixel, taken in
    passes of equal size (at most 8), so the number used may be rounded to a multiple of the pass count.
    ``target_rel_noise``: keep adding passes until the ``noise_metric`` reaches it or ``max_samples``
    (default 64 × ``samples``, at most 65 536) is spent.  ``ior``: refractive index of the liquid.
    ``density_scale`` multiplies σt and σs (a concentrated or diluted preview).  ``exposure``: EV for the
    PNG only.  ``max_depth``: longest path; ``"auto"``: the shortest that loses at most
    ``depth_tolerance`` of the light in the liquid (:func:`depth_budget`, at most :data:`AUTO_MAX_DEPTH`).  ``rr_depth``: path length from which Mitsuba's Russian
    roulette starts (default: never; see the integrator's comment).  ``phase_tolerance``: see
    :func:`tabulate_phase`.  ``channel_grouping``: which channels share a render (see :func:`_group`).
    ``time_budget_s``: start no new pass after this many seconds (at least one pass is rendered); the
    result says how many samples it got (a worker's answer to its time limit, not a failure).

    ``concentration``: how much stronger the rendered liquid is than the sample whose σt, σs are given —
    the measurement's dilution factor, to see the undiluted liquid (σt, σs × concentration × density_scale).
    When None it comes from ``conditions`` (the measurement conditions, a mapping or object; see
    :func:`concentration_from_conditions`), else 1.  ``denoise``: also denoise with Open Image Denoise
    guided by an albedo/normal render (:data:`AOV_SAMPLES` spp); None: when ``pyoidn`` is installed.
    Both images are kept (``image`` noisy, ``denoised``).  ``progress(stage, done, total)`` is called
    after every pass (``"render"``, samples per pixel so far and planned) and around denoising
    (``"denoise"``, 0 or 1 of 1).
    """
    t0 = time.perf_counter()
    width, height, samples, seed, max_depth, rr_depth, cap = _checked_arguments(
        scene, width=width, height=height, samples=samples, seed=seed, max_depth=max_depth, rr_depth=rr_depth,
        channel_grouping=channel_grouping, noise_metric=noise_metric, target_rel_noise=target_rel_noise,
        max_samples=max_samples, ior=ior, density_scale=density_scale, time_budget_s=time_budget_s,
        exposure=exposure,
    )
    notes: list[str] = []
    conc = _concentration_factor(concentration, conditions, notes)
    denoise = _resolve_denoise(denoise, notes)

    channels = _parse_media(media, float(density_scale) * conc, phase_tolerance)
    groups, group_notes = _group(channels, channel_grouping)
    notes += group_notes
    depth = _path_depth(channels, max_depth, scene=scene, tolerance=depth_tolerance, rr_depth=rr_depth, notes=notes)
    mi = _mi()
    notes += variant_notes()
    passes0, spp_pass = _split_samples(samples, notes)
    scenes, infos, aov_scene = _load_scenes(
        mi, scene, groups, width=width, height=height, ior=float(ior), max_depth=depth, spp_pass=spp_pass,
        rr_depth=rr_depth, denoise=denoise, notes=notes,
    )

    loop = _PassLoop(
        mi, scenes, infos, (height, width), seed=seed, spp_pass=spp_pass, noise_metric=noise_metric, t0=t0,
        time_budget_s=time_budget_s, progress=progress,
    )
    cur = loop.run_first(passes0, notes)
    converged: bool | None = None
    if target_rel_noise is not None:
        converged = loop.refine(cur, float(target_rel_noise), cap, passes0, notes)

    image = loop.acc.mean().astype(np.float32)
    mean_noise, pixel_noise = loop.acc.noise()
    renderer = renderer_name(depth, rr_depth)
    denoised: NDArray[np.float32] | None = None
    denoise_s: float | None = None
    if denoise:
        denoised, denoise_s = _denoise_preview(mi, aov_scene, image, seed=seed, infos=infos, progress=progress,
                                               notes=notes)
    rel_noise = loop.metric()
    text = _png_text(
        renderer, scene=scene, samples=loop.k * spp_pass, rel_noise=rel_noise, noise_metric=noise_metric,
        channels=channels, infos=infos, variant=mi.variant(), concentration=conc * float(density_scale),
        denoised=denoised is not None,
    )
    png_noisy = encode_png(image, exposure=exposure, text=text)
    png = png_noisy if denoised is None else encode_png(denoised, exposure=exposure, text=text)
    return RenderOutput(
        image=image, png=png, rel_noise=rel_noise, noise_metric=noise_metric, mean_rel_noise=mean_noise,
        pixel_rel_noise=pixel_noise, samples=loop.k * spp_pass, passes=loop.k, seconds=time.perf_counter() - t0,
        renderer=renderer, scene=scene, groups=tuple(infos), notes=tuple(notes), converged=converged,
        history=tuple(loop.history), variant=str(mi.variant()), denoised=denoised, png_noisy=png_noisy,
        denoise_seconds=denoise_s, concentration=conc * float(density_scale), max_depth=depth,
    )


def render_backdrop(
    scene: Literal["tank", "sphere", "glass"] | str = "tank",
    *,
    width: int = 256,
    height: int = 256,
    samples: int = 64,
    seed: int = 0,
    max_depth: int = 1024,
) -> NDArray[np.float32]:
    """The scene without the liquid (the ``glass`` scene keeps its empty glass): linear HxWx3."""
    if scene not in SCENES:
        raise ValueError(f"scene = {scene!r} is not one of {list(SCENES)}")
    mi = _mi()
    with tempfile.TemporaryDirectory(prefix="phasecat-render-") as tmp:
        d = _scene_dict(
            mi, scene, width=_check_int("width", width, 1, 8192), height=_check_int("height", height, 1, 8192),
            medium=None, ior=1.0, max_depth=max_depth, spp=samples, mesh_dir=Path(tmp),
        )
        sc = mi.load_dict(d)
    img = np.asarray(mi.render(sc, seed=_pass_seed(seed, 0), spp=_check_int("samples", samples, 1, 1 << 20)))
    return np.asarray(img[..., :3], dtype=np.float32)
