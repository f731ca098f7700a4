"""Screenshots of Phasecat's HTML pages (the campaign report, a catalogue snapshot) in headless Chromium,
for the documentation.  Debian's ``chromium`` driven by Playwright (the test extra); nothing is downloaded.

    python -m phasecat.testing.screenshot demo-output/campaign-report/index.html docs/campaign-report.png \\
        --selector '#plots-milk-diluted-G'

takes the campaign report that ``make demo`` writes and saves the element ``--selector`` names (here the
plots of one medium's channel), or the top of the page without it.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path

#: headless, offline: no GPU, no sandbox (containers), no network of its own
CHROMIUM_ARGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync")


def chromium_path() -> str | None:
    """The system's Chromium, or None."""
    return shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None)


def screenshot(html: str | Path, out: str | Path, *, selector: str | None = None, width: int = 1320) -> Path:
    """Open ``html`` (a file) in a ``width``-pixel window and save a PNG of the element ``selector``
    (the first match) or of the window; returns ``out``.

    Raises:
        FileNotFoundError: no such page, or no Chromium.
        ValueError: nothing on the page matches ``selector``.
    """
    page_path = Path(html).resolve()
    if not page_path.is_file():
        raise FileNotFoundError(f"no page at {str(html)!r} (run 'make demo' for the campaign report)")
    exe = chromium_path()
    if exe is None:
        raise FileNotFoundError("chromium not found (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, args=list(CHROMIUM_ARGS), headless=True)
        try:
            page = browser.new_page(viewport={"width": width, "height": 900})
            page.goto(page_path.as_uri())
            page.wait_for_load_state("load")
            if selector is None:
                page.screenshot(path=str(out))
            else:
                element = page.query_selector(selector)
                if element is None:
                    raise ValueError(f"nothing in {page_path.name} matches the selector {selector!r}")
                element.scroll_into_view_if_needed()
                element.screenshot(path=str(out))
        finally:
            browser.close()
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m phasecat.testing.screenshot", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("html", help="the page (a file)")
    parser.add_argument("out", help="the PNG to write")
    parser.add_argument("--selector", default=None, help="CSS selector of the element to take (default: the window)")
    parser.add_argument("--width", type=int, default=1320, help="window width, pixels")
    args = parser.parse_args(argv)
    try:
        path = screenshot(args.html, args.out, selector=args.selector, width=args.width)
    except (FileNotFoundError, ValueError) as exc:
        print(f"screenshot: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
