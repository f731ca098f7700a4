"""The catalogue's HTML page (Jinja2, autoescaped), served live or written as a static snapshot.

The same templates serve both; only the link builder differs: ``LiveLinks``
points at the API, ``StaticLinks`` at files next to the page.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from jinja2 import Environment, FileSystemLoader, select_autoescape

from phasecat.schemas import Channel
from phasecat.schemas.catalogue import MediumPublic, PhaseFunctionVersionPublic, PhaseFunctionVersionSummary

from .exports import FORMATS
from .http import links
from .mapping import pick_featured

TEMPLATES = Path(__file__).with_name("templates")
_env = Environment(
    loader=FileSystemLoader(TEMPLATES), autoescape=select_autoescape(["html"]), trim_blocks=True
)
_env.filters["deg"] = lambda rad: f"{math.degrees(rad):.1f}"


@dataclass(frozen=True)
class Links:
    """Where the page's links lead: the live app's routes, or files of a static snapshot.

    ``static`` False: absolute paths of the app (``api`` the API's prefix); True: paths relative to the
    page, ``root`` leading from the page to the snapshot's top.
    """

    static: bool = False
    root: str = ""

    def index(self) -> str:
        return f"{self.root}index.html" if self.static else "/"

    def medium(self, slug: str) -> str:
        return f"{self.root}media/{slug}/index.html" if self.static else f"/media/{slug}"

    def medium_plot(self, slug: str) -> str:
        return (
            f"{self.root}media/{slug}/plot.png"
            if self.static
            else f"{links.medium_path(slug)}/plot.png?version=latest"
        )

    def version_file(self, slug: str, channel: str, version: int, suffix: str) -> str:
        """A snapshot file of a version (``v3.png``, ``v3.csv``, …)."""
        return f"{self.root}media/{slug}/{channel}/v{version}.{suffix}"

    def version_plot(self, slug: str, channel: str, version: int) -> str:
        if self.static:
            return self.version_file(slug, channel, version, "png")
        return f"{links.channel_path(slug, channel)}/plot.png?version={version}"

    def version_json(self, slug: str, channel: str, version: int) -> str:
        if self.static:
            return self.version_file(slug, channel, version, "json")
        return links.version_path(slug, channel, version)

    def lineage(self, slug: str, channel: str, version: int) -> str:
        """Everything behind the version (frames, calibration, algorithm, parents, reasons)."""
        if self.static:
            return self.version_file(slug, channel, version, "lineage.json")
        return f"{links.version_path(slug, channel, version)}/lineage"

    def export(self, slug: str, channel: str, version: int, fmt: str) -> str:
        if self.static:
            return self.version_file(slug, channel, version, FORMATS[fmt][1])
        return f"{links.channel_path(slug, channel)}/export?format={fmt}&version={version}"

    def api_medium(self, slug: str) -> str:
        return f"{self.root}media/{slug}/medium.json" if self.static else links.medium_path(slug)

    def preview(self, slug: str, channel: str, version: int) -> str:
        if self.static:
            return self.version_file(slug, channel, version, "preview.png")
        return f"{links.version_path(slug, channel, version)}/preview.png"


def LiveLinks() -> Links:  # noqa: N802 — reads as the kind of links it makes
    return Links(static=False)


def StaticLinks(root: str = "") -> Links:  # noqa: N802
    return Links(static=True, root=root)


def render_index(
    media: Sequence[MediumPublic],
    *,
    q: str,
    links: Links,
    previews: dict[str, tuple[Channel, int]] | None = None,
) -> str:
    """The media list; ``previews``: slug → (channel, version) of the preview shown as its thumbnail."""
    thumbs = {slug: links.preview(slug, ch.value, n) for slug, (ch, n) in (previews or {}).items()}
    return _env.get_template("index.html").render(media=media, q=q, links=links, thumbs=thumbs)


def featured_preview(
    histories: dict[Channel, list[PhaseFunctionVersionSummary]],
) -> PhaseFunctionVersionSummary | None:
    """The version whose preview the page shows large (the rule of :func:`repository.pick_featured`)."""
    by_key = {
        (v.medium, v.channel, v.version): v for vs in histories.values() for v in vs if v.preview_image_url
    }
    picks = pick_featured(
        [(m, ch, n, v.created_at, "latest" in v.aliases) for (m, ch, n), v in by_key.items()]
    )
    return next((by_key[(m, ch, n)] for m, (ch, n) in picks.items()), None)


def preview_src(v: PhaseFunctionVersionSummary, links: Links) -> str | None:
    """Where the page loads a version's preview from (an external URL as it is)."""
    url = v.preview_image_url
    if url is None or url.startswith(("http://", "https://")):
        return url
    return links.preview(v.medium, v.channel.value, v.version)


_env.globals["preview_src"] = preview_src


#: versions per channel the page can overlay, and samples per curve it embeds
OVERLAY_VERSIONS = 20
OVERLAY_POINTS = 361


def overlay_curve(v: PhaseFunctionVersionPublic) -> dict[str, Any]:
    """A version's curve as the page's overlay draws it: θ (degrees) and log₁₀ p, thinned, plus its labels."""
    theta = np.asarray(v.table.theta)
    p = np.asarray(v.table.values)
    keep = np.unique(np.linspace(0, len(theta) - 1, min(len(theta), OVERLAY_POINTS)).round().astype(int))
    return {
        "deg": [round(float(x), 3) for x in np.degrees(theta[keep])],
        "log10p": [round(float(x), 4) for x in np.log10(np.maximum(p[keep], 1e-30))],
        "label": f"v{v.version} · {v.status.value} · {v.method or 'method unknown'}"
        + ("".join(f" · {q.severity}: {q.code}" for q in v.quality_flags)),
    }


def conditions_text(medium: MediumPublic) -> list[str]:
    """A medium's measurement conditions as short phrases with their units (empty when none are known)."""
    c = medium.conditions
    if c is None:
        return []
    parts = [f"dilution 1 : {c.dilution:g}" if c.dilution is not None else None,
             f"{c.temperature_c:g} °C" if c.temperature_c is not None else None,
             c.base, c.camera, c.notes]
    return [p for p in parts if p]


def render_medium(
    medium: MediumPublic,
    histories: dict[Channel, list[PhaseFunctionVersionSummary]],
    *,
    links: Links,
    curves: dict[Channel, dict[int, dict[str, Any]]] | None = None,
) -> str:
    """One medium's page; ``curves``: channel → version → :func:`overlay_curve`, for the overlay plot."""
    has_latest = any("latest" in c.aliases for c in medium.channels)
    coeffs: list[dict[str, Any]] = []
    for ch in Channel:
        c = medium.coefficients.get(ch)
        if c is None:
            continue
        coeffs.append({"channel": ch.value, "sigma_t": c.sigma_t, "sigma_s": c.sigma_s, "albedo": c.albedo})
    return _env.get_template("medium.html").render(
        medium=medium,
        histories=[(ch.value, histories.get(ch, [])) for ch in Channel],
        has_latest=has_latest,
        featured=featured_preview(histories),
        coefficients=coeffs,
        conditions=conditions_text(medium),
        formats=list(FORMATS),
        links=links,
        curves={ch.value: {str(n): c for n, c in (curves or {}).get(ch, {}).items()} for ch in Channel},
    )
