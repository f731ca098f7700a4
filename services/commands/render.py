"""``phasecat render``: a preview image of a medium rendered with its phase functions (Mitsuba 3).

Three sources of the medium:

* ``--extraction result.json`` — the tables of an ``ExtractionResult`` (σt, σs from the coefficients the
  extraction estimated, or ``--sigma-t/--sigma-s``);
* ``--phase SPEC --sigma-t R,G,B --sigma-s R,G,B`` — a model (``hg:0.9``, ``2hg:…``, ``mie:…``, ``table:FILE``);
* ``--medium SLUG [--version N]`` — the catalogue (``PHASECAT_DATABASE_URL``), rendered here; with
  ``--submit`` the request goes to the ``render`` queue instead and the worker stores and attaches it.

The liquid is rendered at its own concentration: σt, σs × ``--concentration`` (the dilution factor of the
measured sample), or the dilution in the extraction's measurement conditions when it has them.

Writes ``--out`` (sRGB PNG, denoised with Intel Open Image Denoise when ``pyoidn`` is installed) and the
noisy image next to it (``--noisy-out``, default ``OUT.noisy.png``); shows progress on stderr; prints one
line (variant, size, samples, noise, denoised, seconds) — or, with ``--json``, the full summary (samples,
noise, groups, notes, seconds) as JSON on stdout.  Notes go to stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from ._argtypes import CHANNELS, coefficients, size_type
from ._output import check_output_path
from .catalogue.common import require_existing_sqlite

_size = size_type(minimum=16, maximum=4096, example="256x256")


#: The scenes of :data:`phasecat.pipelines.render.SCENES`, repeated so that ``phasecat --help`` does not import
#: numpy and Mitsuba (a test keeps the two in step).
SCENE_CHOICES: tuple[str, ...] = ("tank", "sphere", "glass")


def register(subparsers: Any) -> None:
    SCENES = SCENE_CHOICES
    p = subparsers.add_parser(
        "render",
        help="render a preview image of a medium with its measured phase functions (Mitsuba 3)",
        description="Render the medium as a homogeneous volume in a small scene (a tank, a sphere or a "
        "drinking glass in front of a checkerboard light box) with a volumetric path tracer that samples "
        "the tabulated phase function. σ in mm⁻¹; the scene is in millimetres.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--extraction", type=Path, help="ExtractionResult JSON whose tables to render")
    src.add_argument("--phase", help="phase spec for every channel: hg:G | 2hg:W,G1,G2 | mie:… | table:FILE")
    src.add_argument("--medium", help="catalogue medium slug (database from PHASECAT_DATABASE_URL)")
    p.add_argument("--version", type=int, default=None, help="catalogue version of every channel for --medium; latest if absent")
    p.add_argument("--sigma-t", type=coefficients, default=None, help="extinction σt, mm⁻¹: R,G,B or one value")
    p.add_argument("--sigma-s", type=coefficients, default=None, help="scattering σs, mm⁻¹: R,G,B or one value")
    p.add_argument("--scene", choices=SCENES, default="glass", help="preview scene")
    p.add_argument("--size", type=_size, default=(512, 512), help="image WIDTHxHEIGHT")
    p.add_argument("--samples", type=int, default=64, help="samples per pixel (the first passes, with --target-noise)")
    p.add_argument("--target-noise", type=float, default=None, help="add passes until this relative noise")
    p.add_argument("--max-samples", type=int, default=None, help="cap of samples per pixel with --target-noise")
    p.add_argument("--noise-metric", choices=("pixel", "mean"), default="pixel",
                   help="pixel: rms pixel standard error / image mean; mean: of the image mean")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed → same image)")
    p.add_argument("--ior", type=float, default=1.33, help="refractive index of the liquid (1: index-matched)")
    p.add_argument("--concentration", type=float, default=None,
                   help="dilution factor of the measured sample (400 for 1:400): σt, σs are multiplied by it to "
                   "render the liquid itself; default: the extraction's measurement conditions, else 1")
    p.add_argument("--density-scale", type=float, default=1.0, help="further multiply σt and σs (concentrate or dilute)")
    p.add_argument("--no-denoise", action="store_true", help="do not denoise (Open Image Denoise, pyoidn)")
    p.add_argument("--noisy-out", type=Path, default=None,
                   help="where the noisy image goes when the preview is denoised (default: OUT.noisy.png)")
    p.add_argument("--exposure", type=float, default=0.0, help="PNG exposure, EV")
    p.add_argument("--linear", type=Path, default=None, help="also write the linear HxWx3 float32 image (.npy)")
    p.add_argument("--submit", action="store_true", help="with --medium: send to the render queue, print the task id")
    p.add_argument("--wait", type=float, default=None, help="with --submit: wait this many seconds for the result")
    p.add_argument("--out", type=Path, default=None, metavar="FILE", help="output file, PNG (required unless --submit)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=run)


def _coefficients(args: argparse.Namespace, fallback: dict[str, tuple[float, float]] | None = None) -> dict[str, tuple[float, float]]:
    if (args.sigma_t is None) != (args.sigma_s is None):
        raise ValueError("give --sigma-t and --sigma-s together")
    if args.sigma_t is not None:
        return {c: (args.sigma_t[i], args.sigma_s[i]) for i, c in enumerate(CHANNELS)}
    if fallback and all(c in fallback for c in CHANNELS):
        return fallback
    raise ValueError("σt and σs are needed: pass --sigma-t R,G,B and --sigma-s R,G,B (mm⁻¹)")


def _media_from_extraction(args: argparse.Namespace) -> tuple[dict[str, Any], list[str]]:
    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas import Channel, ExtractionResult
    from phasecat.services.usecases.channels import stand_in

    path: Path = args.extraction
    if not path.is_file():
        raise FileNotFoundError(f"--extraction: {path} does not exist")
    try:
        result = ExtractionResult.model_validate_json(path.read_bytes())
    except ValueError as exc:
        raise ValueError(f"--extraction: {path} is not an ExtractionResult: {str(exc).splitlines()[0]}") from None
    tables = {t.channel.value: t for t in result.channels}
    estimated = {
        d.channel.value: (d.coefficients_estimated.sigma_t, d.coefficients_estimated.sigma_s)
        for d in result.diagnostics
        if d.coefficients_estimated is not None
    }
    # the coefficients the extraction used travel with it (given to 'extract', or estimated there)
    estimated.update({c.value: (v.sigma_t, v.sigma_s) for c, v in result.coefficients.items()})
    coeffs = _coefficients(args, estimated)
    notes = []
    if args.concentration is None:
        # the measurement conditions travel with the result when the extraction was given them
        conditions = result.conditions or (result.provenance.conditions if result.provenance is not None else None)
        if conditions is not None:
            # lazy: the renderer: slow to import, not needed for --help
            from phasecat.pipelines.render import concentration_from_conditions

            args.concentration = concentration_from_conditions(conditions)
            if args.concentration is not None:
                notes.append(f"concentration {args.concentration:g} from the dilution in {path.name}'s conditions")
    media = {}
    for c in CHANNELS:
        src = stand_in(Channel(c), tables).value
        if src != c:
            notes.append(f"channel {c} is not in {path.name}: rendered with {src}'s table")
        media[c] = (tables[src], *coeffs[c])
    return media, notes


def _render_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    return {
        "scene": args.scene,
        "width": args.size[0],
        "height": args.size[1],
        "samples": args.samples,
        "seed": args.seed,
        "target_rel_noise": args.target_noise,
        "max_samples": args.max_samples,
        "noise_metric": args.noise_metric,
        "ior": args.ior,
        "density_scale": args.density_scale,
        "concentration": args.concentration,
        "denoise": False if args.no_denoise else None,
        "max_depth": "auto",  # the energy budget's path depth, as the render worker's
    }


def _request(args: argparse.Namespace) -> Any:
    # lazy: the schemas (pydantic models): slow to import, not needed for --help
    from phasecat.schemas import ChannelCoefficients, RenderRequest

    versions = None if args.version is None else {c: int(args.version) for c in CHANNELS}
    coefficients = None
    if args.sigma_t is not None or args.sigma_s is not None:
        coefficients = {c: ChannelCoefficients(sigma_t=t, sigma_s=s) for c, (t, s) in _coefficients(args).items()}
    kw = _render_kwargs(args)
    return RenderRequest(
        medium=args.medium, versions=versions, coefficients=coefficients, scene=kw["scene"], width=kw["width"],
        height=kw["height"], samples=kw["samples"], seed=kw["seed"], target_rel_noise=kw["target_rel_noise"],
        max_samples=kw["max_samples"], noise_metric=kw["noise_metric"], ior=kw["ior"],
        density_scale=kw["density_scale"], concentration=kw["concentration"],
    )


def _media_from_catalogue(args: argparse.Namespace) -> tuple[dict[str, Any], list[str], dict[str, int]]:
    # lazy: the catalogue (an optional extra), the settings
    from phasecat.services.catalogue.repository import Catalogue
    from phasecat.services.config import get_settings
    from phasecat.services.usecases.errors import PermanentError
    from phasecat.services.usecases.render import load_render_inputs

    req = _request(args)
    require_existing_sqlite(get_settings().database.url)  # reading a catalogue never creates one
    catalogue = Catalogue.from_url(get_settings().database.url)
    try:
        inputs = load_render_inputs(req, catalogue)
    except PermanentError as exc:
        raise ValueError(str(exc)) from None
    if args.concentration is None and inputs.dilution is not None:
        args.concentration = inputs.dilution  # the liquid as poured, as the render worker shows it
        inputs.notes.append(f"concentration {inputs.dilution:g} from the dilution the measurement conditions state")
    return inputs.media(), inputs.notes, {ch.value: v for ch, v in inputs.versions.items()}


def _submit(args: argparse.Namespace) -> int:
    # lazy: Celery (optional extras); the settings: slow to import, not needed for --help
    from phasecat.services.config import get_settings
    from phasecat.services.worker.app import client_app
    from phasecat.services.worker.names import RENDER, Queue

    req = _request(args)
    app = client_app(get_settings())
    async_result = app.send_task(RENDER, args=[req.model_dump(mode="json")], queue=Queue.RENDER)
    out: dict[str, Any] = {"task_id": async_result.id, "queue": "render", "medium": req.medium}
    if args.wait is not None:
        out["result"] = async_result.get(timeout=args.wait)
    if args.json:
        json.dump(out, sys.stdout, indent=1)
        sys.stdout.write("\n")
    elif "result" in out:
        r = out["result"]
        print(f"render: {req.medium} {r.get('width')}×{r.get('height')}, {r.get('samples')} spp, "
              f"{r.get('wall_seconds', 0):.1f} s → {r.get('image_key')} (task {async_result.id})")
    else:
        print(f"render: submitted {req.medium} to the render queue as task {async_result.id}")
    return 0


class _Progress:
    """A tqdm bar on stderr over samples per pixel, then the denoiser."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.bar: Any = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        # lazy: tqdm, only with a progress bar
        from tqdm import tqdm

        if stage == "render":
            if self.bar is None:
                self.bar = tqdm(total=total, desc="render", unit="spp", file=sys.stderr, mininterval=0.5)
            if total != self.bar.total:
                self.bar.total = total
            self.bar.update(done - self.bar.n)
        elif stage == "denoise" and done == 0 and self.bar is not None:
            self.bar.set_postfix_str("denoising")
            self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run(args: argparse.Namespace) -> int:
    # lazy: the renderer: slow to import, not needed for --help
    from phasecat.pipelines.render import render_preview

    if args.submit:
        if args.medium is None:
            raise ValueError("--submit needs --medium: the worker reads the tables from the catalogue")
        return _submit(args)
    if args.out is None:
        raise ValueError("--out PREVIEW.png is required")
    check_output_path(args.out, option="--out")
    versions: dict[str, int] = {}
    if args.extraction is not None:
        media, notes = _media_from_extraction(args)
    elif args.phase is not None:
        coeffs = _coefficients(args)
        media = {c: (args.phase, *coeffs[c]) for c in CHANNELS}
        notes = []
    else:
        media, notes, versions = _media_from_catalogue(args)
    progress = _Progress(not args.no_progress)
    t0 = time.perf_counter()
    try:
        out = render_preview(media, exposure=args.exposure, progress=progress, **_render_kwargs(args))
    finally:
        progress.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_bytes(out.png)
    noisy_out: Path | None = None
    if out.denoised is not None:
        noisy_out = args.noisy_out or args.out.with_name(f"{args.out.stem}.noisy{args.out.suffix or '.png'}")
        noisy_out.parent.mkdir(parents=True, exist_ok=True)
        noisy_out.write_bytes(out.png_noisy)
    if args.linear is not None:
        # lazy: NumPy: slow to import, not needed for --help
        import numpy as np

        np.save(args.linear, out.image)
    all_notes = [*notes, *out.notes]
    summary = {
        "out": str(args.out),
        "noisy_out": None if noisy_out is None else str(noisy_out),
        "linear": None if args.linear is None else str(args.linear),
        "scene": out.scene,
        "size": [out.image.shape[1], out.image.shape[0]],
        "samples": out.samples,
        "passes": out.passes,
        "rel_noise": out.rel_noise,
        "noise_metric": out.noise_metric,
        "converged": out.converged,
        "denoised": out.denoised is not None,
        "denoise_seconds": None if out.denoise_seconds is None else round(out.denoise_seconds, 3),
        "variant": out.variant,
        "concentration": out.concentration,
        "seconds": round(out.seconds, 3),
        "wall_seconds": round(time.perf_counter() - t0, 3),
        "renderer": out.renderer,
        "versions": versions,
        "groups": [
            {"channels": list(g.channels), "table_points": g.table_points, "g": _num(g.g), "g_table": _num(g.g_table),
             "truncated_fraction": g.truncated_fraction, "sigma_t": g.sigma_t, "sigma_s": g.sigma_s}
            for g in out.groups
        ],
        "notes": all_notes,
    }
    if args.json:
        json.dump(summary, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    for note in all_notes:
        print(f"note: {note}", file=sys.stderr)
    print(_summary_line(summary))
    return 0


def _summary_line(s: dict[str, Any]) -> str:
    """One line for a person: what was rendered, how, how well and where it went."""
    noise = "" if s["rel_noise"] is None else f", noise {s['rel_noise']:.3g}"
    conc = "" if s["concentration"] == 1.0 else f", ×{s['concentration']:g} concentration"
    den = f"denoised in {s['denoise_seconds']:.1f} s" if s["denoised"] else "not denoised"
    noisy = f" (noisy: {s['noisy_out']})" if s["noisy_out"] else ""
    w, h = s["size"]
    return (f"render: {s['scene']} {w}×{h}, {s['variant']}, {s['samples']} spp{noise}{conc}, {den}, "
            f"{s['seconds']:.1f} s → {s['out']}{noisy}")


def _num(value: float) -> float | None:
    return None if value != value else value  # NaN (a group that does not scatter has no g) → null
