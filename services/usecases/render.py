"""Render: a preview image of a catalogued medium, rendered with its measured phase functions.

:func:`run_render` takes a :class:`schemas.RenderRequest` and

1. resolves the catalogue versions (``versions`` per channel, ``latest`` otherwise) and their tables; a
   channel without any version borrows the table of its nearest channel (G for R and B), with a note;
2. takes σt, σs per channel from the request, else from the medium's record, else from the
   coefficients its measurement estimated — or refuses, naming the channel;
3. renders with :func:`phasecat.pipelines.render.render_preview` (the science, no service code);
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

from prometheus_client import Counter, Histogram

from phasecat import schemas
from phasecat.pipelines.render import RENDERER_VERSION, mitsuba_variant
from phasecat.pipelines.render import render_preview as render_image
from phasecat.schemas import Channel, ChannelCoefficients, RenderRequest, RenderResult, canonical_sha256
from phasecat.schemas.catalogue import PhaseFunctionVersionPublic, VersionStatus

from .. import metrics
from ..catalogue.repository import Catalogue, CatalogueError
from ..keys import preview_key
from ..stores import ObjectStore, sha256_bytes
from .channels import stand_in
from .errors import PermanentError
from .results import reuse_or_compute

#: longest path when the request names none (``phasecat.pipelines.render.render_preview``'s default)
DEFAULT_MAX_DEPTH = 1024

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
        elif (est := _estimated_coefficients(found.get(ch), ch)) is not None:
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
    return RenderInputs(tables, versions, content, _coefficients(req, medium, found, notes), notes)


def _newest_draft(catalogue: Catalogue, slug: str, ch: Channel) -> PhaseFunctionVersionPublic | None:
    try:
        for item in catalogue.list_versions(slug, ch, limit=20).items:
            if item.status == VersionStatus.DRAFT:
                return catalogue.get_version(slug, ch, int(item.version))
    except CatalogueError:
        return None
    return None


def _estimated_coefficients(version: PhaseFunctionVersionPublic | None, ch: Channel) -> ChannelCoefficients | None:
    measurement = version.measurement if version is not None else None
    for diag in measurement.diagnostics if measurement is not None else []:
        if diag.get("channel") == ch.value and diag.get("coefficients_estimated"):
            try:
                return ChannelCoefficients.model_validate(diag["coefficients_estimated"])
            except ValueError:
                return None
    return None


def render_key(req: RenderRequest, inputs: RenderInputs) -> str:
    """Idempotency key: table contents, versions, coefficients, options, renderer."""
    import mitsuba  # seconds to import: only a render (never a client or another queue) loads it

    options = req.model_dump(mode="json", exclude={"versions", "coefficients", "attach_preview", "schema_version"})
    if options.get("max_depth") is None:  # the renderer's default: keys of earlier requests stay valid
        options.pop("max_depth", None)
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


def _render(req: RenderRequest, inputs: RenderInputs, key: str, store: ObjectStore,
            time_budget_s: float | None) -> RenderResult:
    """Render, store the PNG content-addressed; the result is not attached yet."""
    t0 = time.perf_counter()
    try:
        out = render_image(
            inputs.media(), scene=req.scene, width=req.width, height=req.height, samples=req.samples, seed=req.seed,
            target_rel_noise=req.target_rel_noise, max_samples=req.max_samples, noise_metric=req.noise_metric,
            ior=req.ior, density_scale=req.density_scale, time_budget_s=time_budget_s,
            max_depth=DEFAULT_MAX_DEPTH if req.max_depth is None else req.max_depth,
        )
    except ValueError as exc:
        raise PermanentError(f"render of {req.medium}: {exc}") from exc
    RENDER_SECONDS.labels(req.scene).observe(time.perf_counter() - t0)
    RENDER_SAMPLES.inc(out.samples)
    RENDER_PIXELS.inc(req.width * req.height)
    sha = sha256_bytes(out.png)
    image_key = preview_key(sha)
    store.put_bytes(image_key, out.png, sha256=sha, content_type="image/png",
                    metadata={"kind": "render_preview", "medium": req.medium, "render-key": key})
    return RenderResult(
        medium=req.medium, versions=inputs.versions, image_key=image_key, image_sha256=sha, width=req.width,
        height=req.height, samples=out.samples, wall_seconds=round(out.seconds, 6), rel_noise=out.rel_noise,
        renderer=out.renderer, scene=out.scene, noise_metric=out.noise_metric, converged=out.converged,
        channel_groups=[[Channel(c) for c in g.channels] for g in out.groups], coefficients=inputs.coefficients,
        notes=[*inputs.notes, *out.notes], attached={}, result_key=key,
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
