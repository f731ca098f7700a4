"""Host driver of the photon tracer: engine choice, channel de-duplication, adaptive stopping,
results as arrays (:class:`SimulationOutput`) and as the ``schemas.SimulationResult`` message.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from . import analytic
from .scene import Medium, SlabScene
from .tally import DEFAULT_MAX_EVENTS, BatchTallies, TallyValue

__all__ = [
    "DEFAULT_MS_THRESHOLD",
    "ChannelOutput",
    "ScreenProfile",
    "SimulationOutput",
    "choose_engine",
    "simulate",
    "simulate_request",
    "simulated_profiles",
]

Engine = Literal["auto", "mc", "analytic"]
Backend = Literal["opencl", "numpy"]

#: ``engine="auto"`` skips Monte Carlo when the estimated multiply-scattered energy is below this
#: fraction of the singly-scattered energy (pipelines/photon/analytic.py explains the estimate).
DEFAULT_MS_THRESHOLD = 0.01
#: Version of the photon engine (transport physics, kernels, tallies).  It is part of every simulation's
#: result key, so bump it with any change that can alter a result: workers then compute anew instead of
#: serving the old engine's results.
ENGINE_VERSION = "3"
#: Photon cap of adaptive runs when ``max_photons`` is not given.
DEFAULT_MAX_PHOTONS = 1_000_000_000
#: Tallies whose relative standard error ``target_rel_error`` applies to by default.
DEFAULT_TARGET_TALLIES = ("diffuse_reflectance", "diffuse_transmittance")


@dataclass(frozen=True)
class ScreenProfile:
    """A radial screen profile: bin-mean irradiance per unit beam power (mm⁻²) on annuli.

    ``as_arrays()`` gives ``(r_edges_mm, irradiance)``, the (edges, bin means) form that
    ``phasecat.pipelines.synth`` accepts in ``profiles=``; calling the profile interpolates linearly
    between bin centres (constant in the first bin, zero beyond the last edge).
    """

    r_edges_mm: np.ndarray
    irradiance: np.ndarray
    stderr: np.ndarray

    def as_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return self.r_edges_mm.copy(), self.irradiance.copy()

    def __call__(self, r_mm: Any) -> np.ndarray:
        r = np.asarray(r_mm, dtype=np.float64)
        centres = 0.5 * (self.r_edges_mm[1:] + self.r_edges_mm[:-1])
        out = np.interp(r, centres, self.irradiance, left=float(self.irradiance[0]), right=0.0)
        return np.where(r > self.r_edges_mm[-1], 0.0, out)


@dataclass
class ChannelOutput:
    """Results of one channel: tallies per incident photon, radial irradiance by order."""

    channel: str
    tallies: dict[str, TallyValue]
    r_edges_mm: np.ndarray
    radial: np.ndarray           # (3, bins): orders 0, 1, ≥2; mm⁻² per unit beam power
    radial_stderr: np.ndarray    # (3, bins)
    photons: int
    shared_with: list[str] = field(default_factory=list)

    def profile(self, *, include_unscattered: bool = False) -> ScreenProfile:
        """Scattered light on the screen (orders ≥ 1), optionally with the unscattered beam."""
        rows = [0, 1, 2] if include_unscattered else [1, 2]
        val = self.radial[rows].sum(axis=0)
        err = np.sqrt(np.sum(self.radial_stderr[rows] ** 2, axis=0))
        return ScreenProfile(self.r_edges_mm.copy(), val, err)

    @property
    def total_transmittance(self) -> TallyValue:
        a, b = self.tallies["unscattered_transmittance"], self.tallies["diffuse_transmittance"]
        return TallyValue(a.value + b.value, math.hypot(a.stderr, b.stderr))


@dataclass
class SimulationOutput:
    channels: list[ChannelOutput]
    photons: int                 # photons traced (distinct media only)
    wall_seconds: float
    device: str
    seed: int
    engine: str                  # "mc" or "analytic"
    engine_reason: str

    @property
    def photons_per_second(self) -> float:
        return self.photons / self.wall_seconds if self.wall_seconds > 0 else 0.0

    def channel(self, name: str) -> ChannelOutput:
        for c in self.channels:
            if c.channel == name:
                return c
        raise KeyError(f"no channel {name!r} in the result")

    def to_schema(self, request: Any = None) -> Any:
        """The ``schemas.SimulationResult`` message (JSON names fixed by issue 3)."""
        from phasecat.schemas import SimulationResult
        from phasecat.schemas.messages import ChannelSimulation, ChannelTallies, RadialTally, Tally

        chans = []
        for c in self.channels:
            # the truncated weight is reported in engine_reason (the message has no field for it)
            t = {k: Tally(value=v.value, stderr=v.stderr) for k, v in c.tallies.items() if k != "truncated"}
            tallies = ChannelTallies(**t)
            radial = RadialTally(
                r_edges_mm=c.r_edges_mm.tolist(),
                order0=c.radial[0].tolist(), order1=c.radial[1].tolist(), order_ms=c.radial[2].tolist(),
                order0_stderr=c.radial_stderr[0].tolist(), order1_stderr=c.radial_stderr[1].tolist(),
                order_ms_stderr=c.radial_stderr[2].tolist(),
            )
            chans.append(ChannelSimulation(channel=c.channel, tallies=tallies, radial=radial, photons=c.photons,
                                           shared_with=list(c.shared_with)))
        return SimulationResult(photons=self.photons, wall_seconds=self.wall_seconds,
                                photons_per_second=self.photons_per_second, device=self.device, seed=self.seed,
                                engine=self.engine, engine_reason=self.engine_reason, channels=chans,
                                request=request)


def choose_engine(scene: SlabScene, engine: Engine = "auto", *,
                  ms_threshold: float = DEFAULT_MS_THRESHOLD) -> tuple[str, str]:
    """(engine, reason): "analytic" or "mc", and why."""
    if engine not in ("auto", "mc", "analytic"):
        raise ValueError(f"engine = {engine!r} must be 'auto', 'mc' or 'analytic'")
    if engine == "mc":
        return "mc", "Monte Carlo requested"
    limit = analytic.analytic_limitations(scene)
    ratios = {m.channel: analytic.multiple_scattering_ratio(m, scene.depth_mm) for m in scene.media}
    worst_c = max(ratios, key=lambda c: ratios[c])
    worst = ratios[worst_c]
    if engine == "analytic":
        if limit is not None:
            raise ValueError(f"engine 'analytic' cannot model this scene: {limit}")
        return "analytic", (f"analytic single scattering requested; estimated multiple/single scattered energy "
                            f"{worst:.3g} (channel {worst_c})")
    if limit is not None:
        return "mc", f"Monte Carlo: {limit}"
    depths = {m.channel: analytic.reduced_depth(m, scene.depth_mm) for m in scene.media}
    if min(depths.values()) >= analytic.DIFFUSION_MIN_REDUCED_DEPTH:
        thin_c = min(depths, key=lambda c: depths[c])
        return "analytic", (f"diffusion model: optically thick, reduced optical depth (σa + σs(1 − g))·L ≥ "
                            f"{depths[thin_c]:.3g} (channel {thin_c}); no unscattered or singly scattered light "
                            "reaches the screen and Monte Carlo would only re-derive the diffusion answer slowly")
    if worst < ms_threshold:
        return "analytic", (f"analytic single scattering: estimated multiple/single scattered energy {worst:.3g} "
                            f"(channel {worst_c}) is below the threshold {ms_threshold:g}")
    return "mc", (f"Monte Carlo: estimated multiple/single scattered energy {worst:.3g} (channel {worst_c}) "
                  f"reaches the threshold {ms_threshold:g}")


def _diffusion_channel(scene: SlabScene, medium: Medium) -> ChannelOutput:
    d = analytic.diffusion_slab(medium, scene.depth_mm)
    zero = lambda v: TallyValue(float(v), 0.0)  # noqa: E731
    tallies = {
        "specular_reflectance": zero(scene.specular_reflectance),
        "diffuse_reflectance": zero(d.reflectance * (1.0 - scene.specular_reflectance)),
        "unscattered_transmittance": zero(0.0),
        "diffuse_transmittance": zero(d.transmittance * (1.0 - scene.specular_reflectance)),
        "absorbed": zero(d.absorbed * (1.0 - scene.specular_reflectance)),
    }
    radial = np.zeros((3, scene.bins))
    return ChannelOutput(medium.channel, tallies, scene.r_edges_mm, radial, np.zeros_like(radial), 0)


def _analytic_channel(scene: SlabScene, medium: Medium) -> ChannelOutput:
    ss = analytic.single_scattering(medium, scene.depth_mm)
    zero = lambda v: TallyValue(float(v), 0.0)  # noqa: E731
    tallies = {
        "specular_reflectance": zero(0.0),
        "diffuse_reflectance": zero(ss.reflected_once),
        "unscattered_transmittance": zero(ss.unscattered_transmittance),
        "diffuse_transmittance": zero(ss.transmitted_once),
        "absorbed": zero(ss.absorbed_first),
    }
    radial = np.zeros((3, scene.bins))
    radial[0] = analytic.order0_profile(scene, ss.unscattered_transmittance)
    radial[1] = analytic.order1_profile(scene, medium)
    return ChannelOutput(medium.channel, tallies, scene.r_edges_mm, radial, np.zeros_like(radial), 0)


def _mc_channel(scene: SlabScene, medium: Medium, bt: BatchTallies) -> ChannelOutput:
    tallies = {"specular_reflectance": TallyValue(scene.specular_reflectance, 0.0)}
    for name in ("diffuse_reflectance", "unscattered_transmittance", "diffuse_transmittance", "absorbed"):
        tallies[name] = bt.scalar(name)
    if scene.tank.shape != "slab" or bt.scalars[:, 4].any():
        tallies["lost_walls"] = bt.scalar("lost_walls")
    if bt.scalars[:, 5].any():
        tallies["truncated"] = bt.scalar("truncated")
    m, s = bt.radial_irradiance(scene.r_edges_mm)
    return ChannelOutput(medium.channel, tallies, scene.r_edges_mm, m, s, bt.total_photons)


def _progress_bar(total: int, enabled: bool | Callable[[int], None] | None) -> tuple[Callable[[int], None] | None, Any]:
    if callable(enabled):
        return enabled, None
    if not enabled:
        return None, None
    import sys

    from tqdm import tqdm

    bar = tqdm(total=total, unit="ph", unit_scale=True, file=sys.stderr, desc="photons", leave=False)
    return bar.update, bar


def _mc_engine(backend: Backend) -> tuple[Callable[..., BatchTallies], str]:
    """The Monte Carlo tracer of ``backend`` and the device it runs on, in words."""
    # each engine is imported only when a Monte Carlo run needs it
    if backend == "numpy":
        from .reference import run_reference

        return run_reference, "NumPy reference tracer (float64, CPU)"
    from .opencl import get_runtime, run_opencl

    return run_opencl, get_runtime().description


def _trace_medium(
    runner: Callable[..., BatchTallies],
    scene: SlabScene,
    med: Medium,
    *,
    photons: int,
    seed: int,
    cap: int,
    target_rel_error: float | None,
    target_tallies: Sequence[str],
    backend: Backend,
    launch: dict[str, Any],
    max_events: int,
    update: Callable[[int], None] | None,
    bar: Any,
) -> tuple[BatchTallies, int]:
    """Trace one medium with ``runner``: ``photons`` photons, then, with a ``target_rel_error``, rounds of
    new photon indices until every tally in ``target_tallies`` reaches it or ``cap`` photons are traced.
    Returns the summed tallies and the number of photons traced."""
    bt = BatchTallies.zeros(scene.bins)
    done = 0
    n = photons
    while True:
        kwargs = dict(launch)
        kwargs["max_events"] = max_events
        if backend == "opencl":
            kwargs["progress"] = update
        part = runner(scene, med, photons=n, seed=seed, first_index=done, **kwargs)
        if backend == "numpy" and update is not None:
            update(n)
        bt += part
        done += n
        if target_rel_error is None or done >= cap:
            break
        worst = _worst_rel_error(bt, target_tallies)
        if worst <= target_rel_error:
            break
        # stderr ∝ 1/√N: the photons the target needs, plus 10 %.
        need = int(math.ceil(done * (worst / target_rel_error) ** 2 * 1.1))
        n = int(min(cap - done, max(need - done, done // 10, 1)))
        if bar is not None:
            bar.total += n
    return bt, done


def simulate(
    scene: SlabScene,
    *,
    photons: int = 1_000_000,
    seed: int = 1,
    engine: Engine = "auto",
    target_rel_error: float | None = None,
    target_tallies: Sequence[str] = DEFAULT_TARGET_TALLIES,
    max_photons: int | None = None,
    ms_threshold: float = DEFAULT_MS_THRESHOLD,
    backend: Backend = "opencl",
    progress: bool | Callable[[int], None] | None = None,
    max_events: int = DEFAULT_MAX_EVENTS,
    **launch: Any,
) -> SimulationOutput:
    """Simulate ``scene``; every channel with an identical (σt, σs, phase) is traced once.

    Args:
        photons: photons per distinct medium (the first round when ``target_rel_error`` is set).
        seed: the result depends only on (seed, photon index): same seed → same numbers.  Distinct
            media reuse the same photon indices (common random numbers), so differences between
            channels are less noisy than those of independent runs.
        engine: "mc", "analytic" (exact single scattering, matched slab) or "auto" (analytic when
            the estimated multiple scattering is below ``ms_threshold`` of the single scattering).
        target_rel_error: keep tracing (new photon indices) until the relative standard error of
            every tally in ``target_tallies`` is at most this, or ``max_photons`` is reached.
        backend: "opencl" (the kernel) or "numpy" (the float64 reference tracer; slow).
        progress: True for a tqdm bar on stderr, or a callable receiving photon increments.
        max_events: events per photon after which a photon still in the medium is stopped; its
            weight is the ``truncated`` tally and ``engine_reason`` says how much was stopped.
        launch: launch-geometry overrides for the OpenCL engine (``lanes``, ``work_items``,
            ``work_group_size``, ``lockstep_barrier``); results never depend on them.
    """
    if not isinstance(scene, SlabScene):
        raise ValueError(f"scene must be a SlabScene, got {type(scene).__name__}")
    photons = _count("photons", photons)
    max_events = _count("max_events", max_events)
    if max_events >= 1 << 32:
        raise ValueError(f"max_events = {max_events!r} must be below 2^32")
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"seed = {seed!r} must be ≥ 0")
    if target_rel_error is not None:
        target_rel_error = float(target_rel_error)
        if not (math.isfinite(target_rel_error) and target_rel_error > 0):
            raise ValueError(f"target_rel_error = {target_rel_error!r} must be a positive number")
        cap = _count("max_photons", max_photons) if max_photons is not None else max(DEFAULT_MAX_PHOTONS, photons)
    else:
        cap = photons
    if backend not in ("opencl", "numpy"):
        raise ValueError(f"backend = {backend!r} must be 'opencl' or 'numpy'")
    for t in target_tallies:
        if t not in DEFAULT_TARGET_TALLIES + ("unscattered_transmittance", "absorbed"):
            raise ValueError(f"target tally {t!r} is not a tally name")

    chosen, reason = choose_engine(scene, engine, ms_threshold=ms_threshold)
    t0 = time.perf_counter()
    groups: dict[tuple[Any, ...], list[Medium]] = {}
    for m in scene.media:
        groups.setdefault(m.key(), []).append(m)

    outputs: dict[str, ChannelOutput] = {}
    traced = 0
    if chosen == "analytic":
        diffusion = reason.startswith("diffusion")
        device = ("diffusion model (pipelines.photon.analytic)" if diffusion
                  else "analytic single scattering (pipelines.forward)")
        for members in groups.values():
            out = (_diffusion_channel if diffusion else _analytic_channel)(scene, members[0])
            _fan_out(out, members, outputs)
    else:
        runner, device = _mc_engine(backend)
        update, bar = _progress_bar(photons * len(groups), progress)
        try:
            for members in groups.values():
                med = members[0]
                bt, done = _trace_medium(
                    runner, scene, med, photons=photons, seed=seed, cap=cap, target_rel_error=target_rel_error,
                    target_tallies=target_tallies, backend=backend, launch=launch, max_events=max_events,
                    update=update, bar=bar,
                )
                traced += done
                out = _mc_channel(scene, med, bt)
                _fan_out(out, members, outputs)
        finally:
            if bar is not None:
                bar.close()
        stopped = {c: o.tallies["truncated"].value for c, o in outputs.items() if "truncated" in o.tallies}
        if stopped:
            worst_c = max(stopped, key=lambda c: stopped[c])
            reason += (f"; photons still in the medium after {max_events:,} events were stopped: "
                       f"{100 * stopped[worst_c]:.3g} % of the beam power (channel {worst_c}, tally 'truncated')")
        if target_rel_error is not None:
            reason += f"; adaptive: target relative error {target_rel_error:g} on {', '.join(target_tallies)}"
    wall = time.perf_counter() - t0
    order = [m.channel for m in scene.media]
    return SimulationOutput([outputs[c] for c in order], traced, wall, device, seed, chosen, reason)


def _count(name: str, value: Any) -> int:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} is not a number") from None
    if not math.isfinite(v) or v < 1 or v != int(v):
        raise ValueError(f"{name} = {value!r} must be a positive whole number")
    return int(v)


def _worst_rel_error(bt: BatchTallies, names: Sequence[str]) -> float:
    worst = 0.0
    for name in names:
        t = bt.scalar(name)
        if t.value > 0:
            worst = max(worst, t.stderr / t.value)
        elif t.stderr > 0:
            worst = math.inf
    return worst


def _fan_out(out: ChannelOutput, members: list[Medium], outputs: dict[str, ChannelOutput]) -> None:
    names = [m.channel for m in members]
    for m in members:
        outputs[m.channel] = ChannelOutput(m.channel, dict(out.tallies), out.r_edges_mm, out.radial, out.radial_stderr,
                                           out.photons, [c for c in names if c != m.channel])


def simulate_request(request: Any, *, progress: bool | Callable[[int], None] | None = None,
                     backend: Backend = "opencl") -> Any:
    """Run a ``schemas.SimulationRequest`` and return the ``schemas.SimulationResult``."""
    scene = SlabScene.from_request(request)
    out = simulate(scene, photons=request.photons, seed=request.seed, engine=str(request.engine.value
                   if hasattr(request.engine, "value") else request.engine),  # type: ignore[arg-type]
                   target_rel_error=request.target_rel_error, max_photons=request.max_photons,
                   backend=backend, progress=progress)
    return out.to_schema(request)


def simulated_profiles(scene: SlabScene, *, photons: int = 1_000_000, seed: int = 1, engine: Engine = "mc",
                       include_unscattered: bool = False, **kwargs: Any) -> dict[str, ScreenProfile]:
    """Per channel, the simulated screen profile of all scattering orders ≥ 1 (plus the unscattered
    beam with ``include_unscattered``), in mm⁻² per unit beam power, ready for
    ``phasecat.pipelines.synth`` (``profiles={c: p.as_arrays() for c, p in ...items()}``)."""
    out = simulate(scene, photons=photons, seed=seed, engine=engine, **kwargs)
    return {c.channel: c.profile(include_unscattered=include_unscattered) for c in out.channels}
