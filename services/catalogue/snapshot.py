"""A static snapshot of the catalogue page: HTML, plots and every export, in one folder."""

from __future__ import annotations

import logging
from pathlib import Path

from schemas import Channel

from . import exports, plots, web
from .repository import Catalogue, NotFound

log = logging.getLogger(__name__)


def write_static_snapshot(database_url: str, out_dir: str | Path) -> Path:
    """Write ``index.html`` and ``media/<slug>/…`` (page, plots, exports) under ``out_dir``.

    Links are relative, so the folder can be opened from disk or served by any
    static file server.  Returns the path of ``index.html``.
    """
    out = Path(out_dir)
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
    index = out / "index.html"
    index.write_text(web.render_index(media, q="", links=web.StaticLinks(root="")), encoding="utf-8")
    for medium in media:
        mdir = out / "media" / medium.slug
        mdir.mkdir(parents=True, exist_ok=True)
        (mdir / "medium.json").write_text(medium.model_dump_json(indent=1), encoding="utf-8")
        histories = {}
        for ch in Channel:
            history = catalogue.list_versions(medium.slug, ch, limit=200).items
            histories[ch] = history
            if history:
                (mdir / ch.value).mkdir(exist_ok=True)
            for summary in history:
                v = catalogue.get_version(medium.slug, ch, summary.version)
                title = f"{medium.slug} · {ch.value} · v{v.version} ({v.status.value})"
                (mdir / ch.value / f"v{v.version}.png").write_bytes(plots.plot_png([v], title=title))
                for fmt, (_, ext) in exports.FORMATS.items():
                    (mdir / ch.value / f"v{v.version}.{ext}").write_bytes(exports.render(v, fmt))
        try:
            latest = catalogue.get_all_channels(medium.slug, "latest")
            (mdir / "plot.png").write_bytes(plots.plot_png(latest.channels, title=f"{medium.slug} · latest"))
        except NotFound:
            pass
        page_html = web.render_medium(medium, histories, links=web.StaticLinks(root="../../"))
        (mdir / "index.html").write_text(page_html, encoding="utf-8")
    log.info("catalogue snapshot of %d media in %s", len(media), out)
    return index
