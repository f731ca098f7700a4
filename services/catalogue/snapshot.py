"""A static snapshot of the catalogue page: HTML, plots, previews and every export, in one folder."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from phasecat.schemas import Channel

from . import exports, plots, web
from .errors import NotFound
from .lineage import version_lineage
from .mapping import pick_featured
from .repository import Catalogue

log = logging.getLogger(__name__)


def write_static_snapshot(database_url: str, out_dir: str | Path, *, store_url: str | None = None) -> Path:
    """Write ``index.html`` and ``media/<slug>/…`` (page, plots, previews, exports) under ``out_dir``.

    Links are relative, so the folder can be opened from disk or served by any
    static file server.  Preview PNGs are copied from the object store at
    ``store_url`` (``PHASECAT_STORE_URL`` by default; opened only when a version
    has a preview); a preview missing from the store shows as "no render yet".
    Returns the path of ``index.html``.
    """
    out = Path(out_dir)
    store: Any = None

    def copy_preview(key: str, target: Path) -> bool:
        nonlocal store
        from phasecat.services.stores import NotFound as StoreNotFound
        from phasecat.services.stores import open_store

        if key.startswith(("http://", "https://")):
            return True  # the page links to it as it is
        if store is None:
            from .settings import CatalogueSettings

            store = open_store(store_url or CatalogueSettings(database_url=database_url).resolved_store_url())
        try:
            target.write_bytes(store.get_bytes(key))
        except StoreNotFound:
            log.warning("preview %s is missing from %s: left out of the snapshot", key, store.where)
            return False
        return True

    out.mkdir(parents=True, exist_ok=True)
    catalogue = Catalogue.from_url(database_url)
    media = []
    cursor = None
    while True:
        page = catalogue.list_media(cursor=cursor, limit=200)
        media.extend(page.items)
        cursor = page.next_cursor
        if cursor is None:
            break
    copied: list[tuple[str, Channel, int, Any, bool]] = []  # previews the snapshot holds a copy of
    for medium in media:
        mdir = out / "media" / medium.slug
        mdir.mkdir(parents=True, exist_ok=True)
        (mdir / "medium.json").write_text(medium.model_dump_json(indent=1), encoding="utf-8")
        histories = {}
        curves: dict[Channel, dict[int, dict[str, Any]]] = {}
        for ch in Channel:
            history = catalogue.list_versions(medium.slug, ch, limit=200).items
            if history:
                (mdir / ch.value).mkdir(exist_ok=True)
            copied += _copy_previews(catalogue, medium.slug, ch, history, mdir / ch.value, copy_preview)
            histories[ch] = history
            curves[ch] = _write_versions(catalogue, medium.slug, ch, history, mdir / ch.value)
            for summary in history:
                with catalogue.sessions() as s:
                    lineage = version_lineage(s, medium.slug, ch, summary.version)
                (mdir / ch.value / f"v{summary.version}.lineage.json").write_text(
                    lineage.model_dump_json(indent=1), encoding="utf-8")
        try:
            latest = catalogue.get_all_channels(medium.slug, "latest")
            (mdir / "plot.png").write_bytes(plots.plot_png(latest.channels, title=f"{medium.slug} · latest"))
        except NotFound:
            pass
        page_html = web.render_medium(medium, histories, links=web.StaticLinks(root="../../"), curves=curves)
        (mdir / "index.html").write_text(page_html, encoding="utf-8")
    # the index's thumbnails: each medium's featured preview among those copied (the live page's rule)
    thumbs = pick_featured(copied)
    index = out / "index.html"
    index.write_text(
        web.render_index(media, q="", links=web.StaticLinks(root=""), previews=thumbs), encoding="utf-8"
    )
    log.info("catalogue snapshot of %d media in %s", len(media), out)
    return index


def _write_versions(
    catalogue: Catalogue, slug: str, ch: Channel, history: list[Any], folder: Path
) -> dict[int, dict[str, Any]]:
    """Each version's plot and exports into ``folder``; returns the page's overlay curves (newest first)."""
    curves: dict[int, dict[str, Any]] = {}
    for summary in history:
        v = catalogue.get_version(slug, ch, summary.version)
        title = f"{slug} · {ch.value} · v{v.version} ({v.status.value})"
        (folder / f"v{v.version}.png").write_bytes(plots.plot_png([v], title=title))
        for fmt, (_, ext) in exports.FORMATS.items():
            (folder / f"v{v.version}.{ext}").write_bytes(exports.render(v, fmt))
        if len(curves) < web.OVERLAY_VERSIONS:
            curves[v.version] = web.overlay_curve(v)
    return curves


def _copy_previews(
    catalogue: Catalogue, slug: str, ch: Channel, history: list[Any], folder: Path, copy: Any
) -> list[tuple[str, Channel, int, Any, bool]]:
    """Copy each version's preview next to the page; a missing one is dropped from ``history`` (in place).

    Returns (slug, channel, version, created_at, is latest) of the previews copied.
    """
    copied = []
    for k, summary in enumerate(history):
        key = catalogue.get_preview_key(slug, ch, summary.version) if summary.preview_image_url else None
        if key is None:
            continue
        if copy(key, folder / f"v{summary.version}.preview.png"):
            copied.append((slug, ch, summary.version, summary.created_at, "latest" in summary.aliases))
        else:
            history[k] = summary.model_copy(update={"preview_image_url": None})
    return copied
