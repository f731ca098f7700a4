"""Render: a preview image of a catalogued medium, rendered with its measured phase functions.

:func:`run_render` takes a :class:`schemas.RenderRequest` and

1. resolves the catalogue versions (``versions`` per channel, ``latest`` otherwise) and their tables; a
   channel without any version borrows the table of its nearest channel (G for R and B), with a note;
2. takes σt, σs per channel from the request, else from the medium's record, else from the
   coefficients its measurement estimated — or refuses, naming the channel; and the dilution the
   measurement conditions state (the medium's record, else the versions' provenance), which the
   preview undoes (σt, σs × dilution) unless the request names a ``concentration``;
3. renders with :func:`phasecat.pipelines.render.render_preview` (the science, no service code), the
   path depth from the energy budget unless the request names one, and with ``hg_comparison`` the
   measured-vs-Henyey–Greenstein side-by-side (:func:`phasecat.pipelines.render.render_hg_comparison`);
4. stores the PNG content-addressed (``previews/ab/<sha256>.png``) and the :class:`schemas.RenderResult`
   under its idempotency key (``results/render/<key>.json``), both create-only;
5. attaches the image key to every catalogue version it used (``Catalogue.set_preview``).

The key hashes the tables' content hashes, the versions, the coefficients, every render option and the
renderer version, so a repeated request renders nothing: it finds the stored result and only
re-attaches the preview (an idempotent write).  :func:`load_render_inputs` (steps 1 and 2) is also what
``phasecat render --medium`` renders locally.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from prometheus_client import Counter, Histogram

from phasecat import schemas
from phasecat.pipelines.render import RENDERER_VERSION, mitsuba_variant, render_hg_comparison
from phasecat.pipelines.render import render_preview as render_image
from phasecat.schemas import Channel, ChannelCoefficients, RenderRequest, RenderResult, canonical_sha256
from phasecat.schemas.catalogue import PhaseFunctionVersionPublic, VersionStatus

from .. import metrics
from ..catalogue.exports import estimated_coefficients, stated_dilution
from ..catalogue.repository import Catalogue, CatalogueError
from ..keys import preview_key
from ..stores import ObjectStore, sha256_bytes
from .channels import stand_in
from .errors import PermanentError
from .results import reuse_or_compute

RENDER_SECONDS = Histogram(
    "phasecat_render_seconds", "Wall time of one preview render (Mitsuba)", ["scene"], buckets=metrics.TASK_BUCKETS
)
RENDER_SAMPLES = Counter("phasecat_render_samples_total", "Samples per pixel rendered, summed over previews")
RENDER_PIXELS = Counter("phasecat_render_pixels_total", "Pixels of the rendered previews")


@dataclass
class RenderInputs:
    """What one request renders: per channel the table, its version and content hash, σt and σs."""

    tables: dict[Channel, schemas.PhaseFunctionTable]
    versions: dict[Channel, int]  # versions used with their own table (the preview is attached to these)
    content: dict[Channel, str]  # content hash of the table each channel is rendered with
    coefficients: dict[Channel, ChannelCoefficients]
    notes: list[str] = field(default_factory=list)
    dilution: float | None = None  #: the measured sample's dilution factor (None: not stated)

    def media(self) -> dict[str, tuple[schemas.PhaseFunctionTable, float, float]]:
        """The renderer's channel map: channel letter → (table, σt, σs), every channel."""
        return {ch.value: (self.tables[ch], self.coefficients[ch].sigma_t, self.coefficients[ch].sigma_s)
                for ch in Channel}


def _find_versions(req: RenderRequest, catalogue: Catalogue, notes: list[str]) -> dict[Channel, PhaseFunctionVersionPublic]:
    found: dict[Channel, PhaseFunctionVersionPublic] = {}
    wanted = req.versions or {}
    for ch in Channel:
        ref: int | str | None = wanted.get(ch)
        try:
            found[ch] = catalogue.get_version(req.medium, ch, ref)
        except CatalogueError as exc:
            if ch in wanted:  # a version asked for by number must exist
                raise PermanentError(f"{req.medium} channel {ch.value} version {ref}: {exc.detail}") from exc
            # nothing published yet: preview the newest draft (reviewing drafts is what previews are for)
            draft = _newest_draft(catalogue, req.medium, ch)
            if draft is not None:
                found[ch] = draft
                notes.append(f"channel {ch.value} has no published version: rendered draft v{draft.version}")
    if not found:
        raise PermanentError(f"medium {req.medium!r} has no phase-function version in the catalogue")
    return found


def _coefficients(req: RenderRequest, medium: schemas.MediumPublic, found: dict[Channel, PhaseFunctionVersionPublic],
                  notes: list[str]) -> dict[Channel, ChannelCoefficients]:
    coefficients: dict[Channel, ChannelCoefficients] = {}
    missing = []
    for ch in Channel:
        if req.coefficients and ch in req.coefficients:
            coefficients[ch] = req.coefficients[ch]
        elif ch in medium.coefficients:
            coefficients[ch] = medium.coefficients[ch]
        elif (est := estimated_coefficients(found.get(ch), ch)) is not None:
            coefficients[ch] = est
            notes.append(f"σt, σs of {ch.value} are the ones its measurement estimated")
        else:
            missing.append(ch.value)
    if missing:
        raise PermanentError(
            f"medium {req.medium!r} has no σt, σs for channel{'s' if len(missing) > 1 else ''} "
            f"{', '.join(missing)}: set them in the catalogue's medium record or pass 'coefficients' in the request"
        )
    return coefficients


def load_render_inputs(req: RenderRequest, catalogue: Catalogue) -> RenderInputs:
    """Resolve the request against the catalogue (raises :class:`PermanentError` for what can never work)."""
    try:
        medium = catalogue.get_medium(req.medium)
    except CatalogueError as exc:
        raise PermanentError(f"medium {req.medium!r}: {exc.detail}") from exc
    notes: list[str] = []
    found = _find_versions(req, catalogue, notes)
    tables: dict[Channel, schemas.PhaseFunctionTable] = {}
    content: dict[Channel, str] = {}
    for ch in Channel:
        src = stand_in(ch, found)
        if src != ch:
            notes.append(f"channel {ch.value} has no version in the catalogue: rendered with {src.value}'s table")
        tables[ch] = found[src].table
        content[ch] = found[src].content_sha256
    versions = {ch: int(v.version) for ch, v in found.items()}
    return RenderInputs(tables, versions, content, _coefficients(req, medium, found, notes), notes,
                        dilution=stated_dilution(medium, list(found.values())))


def concentration_of(req: RenderRequest, inputs: RenderInputs) -> float:
    """The factor on the measured σt, σs: the request's ``concentration``, else the dilution undone, else 1."""
    if req.concentration is not None:
        return float(req.concentration)
    return inputs.dilution if inputs.dilution is not None else 1.0


def _newest_draft(catalogue: Catalogue, slug: str, ch: Channel) -> PhaseFunctionVersionPublic | None:
    try:
        for item in catalogue.list_versions(slug, ch, limit=20).items:
            if item.status == VersionStatus.DRAFT:
                return catalogue.get_version(slug, ch, int(item.version))
    except CatalogueError:
        return None
    return None


def render_key(req: RenderRequest, inputs: RenderInputs) -> str:
    """Idempotency key: table contents, versions, coefficients, options, renderer."""
    import mitsuba  # seconds to import: only a render (never a client or another queue) loads it

    options = req.model_dump(mode="json", exclude={"versions", "coefficients", "attach_preview", "schema_version"})
    options["concentration"] = concentration_of(req, inputs)  # as resolved: a changed dilution renders anew
    return canonical_sha256({
        "tables": {ch.value: h for ch, h in sorted(inputs.content.items())},
        "versions": {ch.value: v for ch, v in sorted(inputs.versions.items())},
        "coefficients": {ch.value: [c.sigma_t, c.sigma_s] for ch, c in sorted(inputs.coefficients.items())},
        "options": options,
        "renderer": [RENDERER_VERSION, mitsuba.__version__, mitsuba_variant()],
    })


def _attach(catalogue: Catalogue, slug: str, versions: dict[Channel, int], image_key: str) -> tuple[dict[Channel, int], list[str]]:
    """Attach the preview to each version (idempotent); returns what was attached and notes on what was not."""
    attached: dict[Channel, int] = {}
    notes: list[str] = []
    for ch, v in sorted(versions.items()):
        try:
            catalogue.set_preview(slug, ch, v, image_key)
            attached[ch] = v
        except CatalogueError as exc:
            notes.append(f"preview not attached to {ch.value} v{v}: {exc.detail}")
    return attached, notes


def _store_png(store: ObjectStore, png: bytes, kind: str, medium: str, key: str) -> tuple[str, str]:
    """Store a PNG content-addressed (create-only); its key and SHA-256."""
    sha = sha256_bytes(png)
    image_key = preview_key(sha)
    store.put_bytes(image_key, png, sha256=sha, content_type="image/png",
                    metadata={"kind": kind, "medium": medium, "render-key": key})
    return image_key, sha


def _render(req: RenderRequest, inputs: RenderInputs, key: str, store: ObjectStore,
            time_budget_s: float | None) -> RenderResult:
    """Render (and the side-by-side when asked), store the PNGs content-addressed; the result is not attached yet."""
    t0 = time.perf_counter()
    conc = concentration_of(req, inputs)
    options: dict[str, Any] = dict(
        scene=req.scene, width=req.width, height=req.height, samples=req.samples, seed=req.seed,
        target_rel_noise=req.target_rel_noise, max_samples=req.max_samples, noise_metric=req.noise_metric,
        ior=req.ior, density_scale=req.density_scale, max_depth="auto" if req.max_depth is None else req.max_depth,
    )
    comparison: tuple[str, str] | None = None
    try:
        out = render_image(inputs.media(), time_budget_s=time_budget_s, concentration=conc, **options)
        if req.hg_comparison:
            half: dict[str, Any] = {**options, "width": max(16, req.width // 2), "height": max(16, req.height // 2),
                    "max_depth": out.max_depth, "target_rel_noise": None}
            cmp = render_hg_comparison(inputs.media(), concentration=conc, time_budget_s=time_budget_s, **half)
            comparison = _store_png(store, cmp.png, "render_hg_comparison", req.medium, key)
    except ValueError as exc:
        raise PermanentError(f"render of {req.medium}: {exc}") from exc
    RENDER_SECONDS.labels(req.scene).observe(time.perf_counter() - t0)
    RENDER_SAMPLES.inc(out.samples)
    RENDER_PIXELS.inc(req.width * req.height)
    image_key, sha = _store_png(store, out.png, "render_preview", req.medium, key)
    notes = list(inputs.notes)
    if req.concentration is None and inputs.dilution is not None and inputs.dilution != 1.0:
        notes.append(f"the measured sample is diluted 1:{inputs.dilution:g}: rendered at the liquid's own "
                     f"concentration (σt, σs × {inputs.dilution:g})")
    return RenderResult(
        medium=req.medium, versions=inputs.versions, image_key=image_key, image_sha256=sha, width=req.width,
        height=req.height, samples=out.samples, wall_seconds=round(time.perf_counter() - t0, 6), rel_noise=out.rel_noise,
        renderer=out.renderer, scene=out.scene, noise_metric=out.noise_metric, converged=out.converged,
        channel_groups=[[Channel(c) for c in g.channels] for g in out.groups], coefficients=inputs.coefficients,
        concentration=out.concentration, max_depth=out.max_depth,
        comparison_key=comparison[0] if comparison else None, comparison_sha256=comparison[1] if comparison else None,
        notes=[*notes, *out.notes], attached={}, result_key=key,
    )


def run_render(
    req: RenderRequest, *, store: ObjectStore, catalogue: Catalogue, time_budget_s: float | None = None
) -> RenderResult:
    """RenderRequest → stored PNG + RenderResult, attached to the catalogue versions (idempotent).

    ``time_budget_s``: the renderer starts no new pass after it (the task passes a share of its soft
    time limit), so a too-ambitious request ends with fewer samples and a note instead of failing.
    """
    inputs = load_render_inputs(req, catalogue)
    key = render_key(req, inputs)
    result, _ = reuse_or_compute(store, "render", key, RenderResult,
                                 lambda: _render(req, inputs, key, store, time_budget_s))
    if not req.attach_preview:
        return result
    attached, notes = _attach(catalogue, req.medium, inputs.versions, result.image_key)
    return result.model_copy(update={"attached": attached, "notes": [*result.notes, *notes]})
