"""Trace photons through the liquid layer of the measurement tank.

MCML-style Monte Carlo on OpenCL, or the exact single-scattering model. Writes a SimulationResult JSON
(tallies with standard errors, radial screen irradiance by scattering order, photons, wall time,
photons per second, device, seed). Channels with identical coefficients and phase function are
simulated once. Units: mm and mm⁻¹.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

from ._argtypes import CHANNELS, channels, coefficients
from ._output import check_output_path, write_output

#: Runs estimated to take longer than this (seconds) need --yes.
CONFIRM_ABOVE_S = 600.0
#: Photon counts from which the run time is estimated first, from a pilot run of PILOT_PHOTONS.
ESTIMATE_FROM_PHOTONS = 50_000_000
PILOT_PHOTONS = 200_000


def _photons(text: str) -> int:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a photon count such as 1e6, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"photon count must be a finite whole number, got {text!r}")
    if not v >= 1 or v != int(v):
        raise argparse.ArgumentTypeError(f"photon count must be a positive whole number, got {text!r}")
    return int(v)


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("simulate", description=__doc__, help="photon transport in the tank: "
                              "reflectance, transmittance, screen profile by scattering order")
    p.add_argument("--depth-mm", type=float, required=True, help="liquid depth L, mm")
    p.add_argument("--sigma-t", type=coefficients, required=True, help="extinction σt, mm⁻¹: one value or R,G,B")
    p.add_argument("--sigma-s", type=coefficients, required=True, help="scattering σs, mm⁻¹: one value or R,G,B")
    p.add_argument("--phase", default="hg:0.9",
                   help="phase function: hg:G | 2hg:W,G1,G2 | table:FILE | mie:d=…,m=…[,wl=…]")
    p.add_argument("--photons", type=_photons, default=1_000_000,
                   help="photons per distinct channel (first round with --target-rel-error)")
    p.add_argument("--seed", type=int, default=1, help="RNG seed; results depend only on seed and photon index")
    p.add_argument("--channels", type=channels, default=list(CHANNELS), help="comma list of channels")
    p.add_argument("--n-above", type=float, default=1.0, help="refractive index above the liquid")
    p.add_argument("--n-medium", type=float, default=1.0, help="refractive index of the liquid")
    p.add_argument("--n-below", type=float, default=1.0, help="refractive index below the liquid (screen side)")
    p.add_argument("--beam-radius-mm", type=float, default=0.0, help="beam radius, mm (0: pencil beam)")
    p.add_argument("--beam-profile", choices=("tophat", "gaussian"), default="tophat",
                   help="finite beam profile (Gaussian: 1/e² radius)")
    p.add_argument("--tank", choices=("slab", "cylinder", "box"), default="slab",
                   help="lateral walls (absorbing): none, a cylinder or a square box")
    p.add_argument("--tank-size-mm", type=float, default=None, help="cylinder radius or box half-width, mm")
    p.add_argument("--bins", type=int, default=100, help="radial bins on the screen")
    p.add_argument("--r-max-mm", type=float, default=None, help="outer radius of the radial tally, mm (default 2·L)")
    p.add_argument("--engine", choices=("auto", "mc", "analytic"), default="auto",
                   help="auto: analytic single scattering when multiple scattering is below 1 %% of it")
    p.add_argument("--target-rel-error", type=float, default=None,
                   help="trace more photons until Rd and Td reach this relative standard error")
    p.add_argument("--max-photons", type=_photons, default=None, help="photon cap of adaptive runs")
    p.add_argument("--backend", choices=("opencl", "numpy"), default="opencl",
                   help="opencl kernel, or the slow float64 NumPy reference tracer")
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="write the SimulationResult JSON to this file (without it, the JSON goes to stdout)")
    p.add_argument("--json", action="store_true",
                   help="print the SimulationResult JSON on stdout (also when --out is given)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--yes", action="store_true",
                   help=f"run even when the estimated time exceeds {CONFIRM_ABOVE_S:g} s (estimated from a short "
                   f"pilot run for {ESTIMATE_FROM_PHOTONS:.0e} photons or more)")
    p.set_defaults(func=run)


def _per_channel(values: list[float], channels: list[str], name: str) -> dict[str, float]:
    if len(values) == 1:
        return {c: values[0] for c in channels}
    full = dict(zip(CHANNELS, values, strict=True))
    return {c: full[c] for c in channels}


def build_request(args: argparse.Namespace) -> Any:
    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas import SimulationRequest
    from phasecat.schemas.messages import ChannelScene, TankGeometry

    st = _per_channel(args.sigma_t, args.channels, "sigma_t")
    ss = _per_channel(args.sigma_s, args.channels, "sigma_s")
    for c in args.channels:
        if ss[c] > st[c] * (1 + 1e-12):
            raise ValueError(f"sigma_s[{c}] = {ss[c]!r} mm⁻¹ exceeds sigma_t = {st[c]!r} mm⁻¹ (albedo > 1)")
        if st[c] < 0 or ss[c] < 0:
            raise ValueError(f"sigma_t and sigma_s must be ≥ 0 mm⁻¹, got {st[c]!r}, {ss[c]!r} for {c}")
    if not args.depth_mm > 0:
        raise ValueError(f"--depth-mm = {args.depth_mm!r} must be > 0 (mm)")
    tank: dict[str, Any] = {"shape": args.tank}
    if args.tank != "slab":
        if args.tank_size_mm is None:
            raise ValueError(f"--tank {args.tank} needs --tank-size-mm")
        tank["radius_mm" if args.tank == "cylinder" else "half_width_mm"] = args.tank_size_mm
    try:
        return SimulationRequest(
            depth_mm=args.depth_mm,
            channels=[ChannelScene(channel=c, sigma_t=st[c], sigma_s=ss[c], phase=args.phase) for c in args.channels],
            n_above=args.n_above, n_medium=args.n_medium, n_below=args.n_below,
            beam_radius_mm=args.beam_radius_mm,
            beam_profile=args.beam_profile if args.beam_radius_mm > 0 else "pencil",
            tank=TankGeometry(**tank), r_max_mm=args.r_max_mm, bins=args.bins, photons=args.photons,
            max_photons=args.max_photons, target_rel_error=args.target_rel_error, seed=args.seed,
            engine=args.engine,
        )
    except Exception as exc:  # pydantic ValidationError: one readable line
        raise ValueError(str(exc).replace("\n", "; ")) from None


def _check_run_time(request: Any, args: argparse.Namespace) -> None:
    """Estimate a large run's time from a pilot run; refuse one above CONFIRM_ABOVE_S without --yes."""
    # lazy: the photon engines (NumPy, PyOpenCL): slow to import, not needed for --help
    from phasecat.pipelines.photon import SlabScene, choose_engine, simulate_request

    planned = max(int(request.photons), int(request.max_photons or 0) if request.target_rel_error else 0)
    if planned < ESTIMATE_FROM_PHOTONS:
        return
    scene = SlabScene.from_request(request)
    engine, _ = choose_engine(scene, request.engine.value)
    if engine != "mc":
        return
    pilot = request.model_copy(update={"photons": PILOT_PHOTONS, "target_rel_error": None, "max_photons": None})
    simulate_request(pilot.model_copy(update={"photons": 1000}), progress=False, backend=args.backend)  # warm-up
    t0 = time.perf_counter()
    res = simulate_request(pilot, progress=False, backend=args.backend)
    dt = max(time.perf_counter() - t0, 1e-3)
    estimate = dt * planned / PILOT_PHOTONS
    hours = estimate / 3600.0
    text = f"{hours:.1f} h" if hours >= 1 else f"{estimate / 60.0:.1f} min"
    print(f"simulate: {planned:.3g} photons per channel will take about {text} on {res.device} "
          f"(pilot: {PILOT_PHOTONS:,} photons in {dt:.2f} s)", file=sys.stderr)
    if estimate > CONFIRM_ABOVE_S and not args.yes:
        raise ValueError(f"--photons {planned:.3g} would take about {text} (more than {CONFIRM_ABOVE_S:g} s); "
                         "pass --yes to run it anyway, or ask for fewer photons")


def run(args: argparse.Namespace) -> int:
    # lazy: the photon engines (NumPy, PyOpenCL): slow to import, not needed for --help
    from phasecat.pipelines.photon import simulate_request

    check_output_path(args.out, option="--out")
    request = build_request(args)
    _check_run_time(request, args)
    result = simulate_request(request, progress=not args.no_progress, backend=args.backend)
    text = result.model_dump_json(indent=1)
    json_out = args.json or args.out is None  # the result must go somewhere
    if args.out is not None:
        write_output(args.out, text + "\n")
    if json_out:
        sys.stdout.write(text + "\n")
    lines = [f"{result.engine}: {result.photons:,} photons in {result.wall_seconds:.2f} s "
             f"({result.photons_per_second / 1e6:.2f} M/s) on {result.device}"
             + (f"; wrote {args.out}" if args.out is not None else "")]
    for ch in result.channels:
        t = ch.tallies
        lines.append(f"  {ch.channel}: Rd {t.diffuse_reflectance.value:.5f} ± {t.diffuse_reflectance.stderr:.5f}, "
                     f"Tt {t.unscattered_transmittance.value + t.diffuse_transmittance.value:.5f} "
                     f"(unscattered {t.unscattered_transmittance.value:.5f}), absorbed {t.absorbed.value:.5f}")
    # human text on stdout unless stdout carries the JSON; then it is a log line on stderr
    print("\n".join(lines), file=sys.stderr if json_out else sys.stdout)
    return 0
