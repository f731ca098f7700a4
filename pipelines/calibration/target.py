"""A printable chessboard for the geometry calibration, at an exact physical scale.

The page is a vector PDF whose size is the paper's (A4 or US letter) and whose coordinates are
millimetres: printed at 100 % (no "fit to page"), one square is exactly ``square_mm``.  A scale bar
and the parameters are printed under the board, so the print can be checked with a ruler and the
command that reads the photograph is on the sheet.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from typing import Any

__all__ = ["PAPER_MM", "ChessboardTarget", "chessboard_pdf"]

#: Paper sizes (portrait width, height) in mm.
PAPER_MM: dict[str, tuple[float, float]] = {"a4": (210.0, 297.0), "letter": (215.9, 279.4)}

#: What a printer leaves blank at each edge, mm (nothing is drawn there).
PRINT_MARGIN_MM = 10.0
#: Height of the scale bar and the text under the board, mm.
FOOTER_MM = 28.0
#: The white border the corner finder needs around the board, in squares (at least this many mm).
QUIET_SQUARES, QUIET_MIN_MM = 0.5, 4.0
MM_PER_INCH = 25.4


@dataclass(frozen=True)
class ChessboardTarget:
    """The drawn target: page size and board position in mm (origin bottom left), its corners."""

    pdf: bytes
    paper: str
    page_mm: tuple[float, float]
    square_mm: float
    pattern: tuple[int, int]  # inner corners (cols, rows): what ``calibrate geometry --pattern`` takes
    board_origin_mm: tuple[float, float]
    scale_bar_mm: float

    @property
    def board_mm(self) -> tuple[float, float]:
        return ((self.pattern[0] + 1) * self.square_mm, (self.pattern[1] + 1) * self.square_mm)

    def as_dict(self) -> dict[str, Any]:
        return {"paper": self.paper, "page_mm": list(self.page_mm), "square_mm": self.square_mm,
                "pattern": f"{self.pattern[0]}x{self.pattern[1]}", "board_mm": list(self.board_mm),
                "board_origin_mm": list(self.board_origin_mm), "scale_bar_mm": self.scale_bar_mm}


def _page(paper: str, board_w: float, board_h: float, quiet: float) -> tuple[float, float]:
    """The paper's size (w, h), turned to landscape when the board is wider than tall (or only fits so)."""
    pw, ph = PAPER_MM[paper]
    options = [(ph, pw), (pw, ph)] if board_w > board_h else [(pw, ph), (ph, pw)]
    return next((o for o in options if _fits(o, board_w, board_h, quiet)), options[0])


def _fits(page: tuple[float, float], board_w: float, board_h: float, quiet: float) -> bool:
    return (board_w + 2 * quiet + 2 * PRINT_MARGIN_MM <= page[0] + 1e-9
            and board_h + 2 * quiet + 2 * PRINT_MARGIN_MM + FOOTER_MM <= page[1] + 1e-9)


def chessboard_pdf(*, square_mm: float, cols: int = 11, rows: int = 8, paper: str = "a4") -> ChessboardTarget:
    """A one-page PDF of a chessboard with ``cols`` × ``rows`` inner corners and squares of ``square_mm``.

    Raises:
        ValueError: in one line, for a size that is not positive, fewer than 3 inner corners a side, an
            unknown paper, or a board that does not fit the paper (naming the largest square that does).
    """
    paper = str(paper).lower()
    if paper not in PAPER_MM:
        raise ValueError(f"paper must be one of {', '.join(PAPER_MM)}, got {paper!r}")
    if not (isinstance(square_mm, (int, float)) and math.isfinite(square_mm) and square_mm > 0):
        raise ValueError(f"square_mm must be a positive number of millimetres, got {square_mm!r}")
    for name, n in (("cols", cols), ("rows", rows)):
        if not (isinstance(n, int) and 3 <= n <= 60):
            raise ValueError(f"{name} (inner corners) must be a whole number from 3 to 60, got {n!r}")
    if cols == rows:
        raise ValueError(f"cols and rows must differ (a square board has no orientation), got {cols}x{rows}")
    bw, bh = (cols + 1) * square_mm, (rows + 1) * square_mm
    quiet = max(QUIET_SQUARES * square_mm, QUIET_MIN_MM)
    page = _page(paper, bw, bh, quiet)
    if not _fits(page, bw, bh, quiet):
        avail_w = page[0] - 2 * PRINT_MARGIN_MM
        avail_h = page[1] - 2 * PRINT_MARGIN_MM - FOOTER_MM
        # the largest square s with (n+1)·s + 2·max(s/2, 4 mm) inside both sides
        best = min(min(a / (n + 2), (a - 2 * QUIET_MIN_MM) / (n + 1))
                   for a, n in ((avail_w, max(cols, rows)), (avail_h, min(cols, rows))))
        raise ValueError(f"a {cols}x{rows} board of {square_mm:g} mm squares ({bw:g} x {bh:g} mm) does not fit "
                         f"{paper.upper()} paper with its margins; the largest square that fits is "
                         f"{math.floor(best * 10) / 10:g} mm")
    x0 = (page[0] - bw) / 2
    y0 = PRINT_MARGIN_MM + FOOTER_MM + quiet + (page[1] - 2 * PRINT_MARGIN_MM - FOOTER_MM - 2 * quiet - bh) / 2
    bar = next(b for b in (100.0, 50.0, 20.0, 10.0) if b <= page[0] - 2 * PRINT_MARGIN_MM - 60.0)
    pdf = _draw(page, (x0, y0), square_mm, cols, rows, bar, paper)
    return ChessboardTarget(pdf=pdf, paper=paper, page_mm=page, square_mm=float(square_mm), pattern=(cols, rows),
                            board_origin_mm=(x0, y0), scale_bar_mm=bar)


def _draw(page: tuple[float, float], origin: tuple[float, float], s: float, cols: int, rows: int, bar: float,
          paper: str) -> bytes:
    """The page as PDF bytes: axes spanning the page in mm, one filled rectangle per black square."""
    # lazy: matplotlib (its PDF backend), only when a target is drawn
    from matplotlib.backends.backend_pdf import FigureCanvasPdf
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    fig = Figure(figsize=(page[0] / MM_PER_INCH, page[1] / MM_PER_INCH))
    FigureCanvasPdf(fig)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(0, page[0])
    ax.set_ylim(0, page[1])
    ax.set_axis_off()
    x0, y0 = origin
    for i in range(cols + 1):
        for j in range(rows + 1):
            if (i + j) % 2 == 0:
                ax.add_patch(Rectangle((x0 + i * s, y0 + j * s), s, s, facecolor="black", edgecolor="none",
                                       linewidth=0, antialiased=False))
    # the scale bar, with a tick every 10 mm (every 1 mm on a 10 mm bar)
    bx, by = PRINT_MARGIN_MM + 5.0, PRINT_MARGIN_MM + FOOTER_MM - 8.0
    step = 1.0 if bar <= 10 else 10.0
    ax.plot([bx, bx + bar], [by, by], color="black", linewidth=0.8, solid_capstyle="butt")
    for k in range(int(round(bar / step)) + 1):
        h = 3.0 if k % 5 == 0 else 1.5
        ax.plot([bx + k * step] * 2, [by, by + h], color="black", linewidth=0.5)
    ax.text(bx + bar + 3.0, by, f"{bar:g} mm", fontsize=8, va="center")
    lines = [
        f"Phasecat chessboard: {cols}x{rows} inner corners ({cols + 1}x{rows + 1} squares), square {s:g} mm, "
        f"{paper.upper()}",
        "Print at 100 % (no 'fit to page'); check the scale bar and one square with a ruler.",
        f"phasecat calibrate geometry IMAGE --pattern {cols}x{rows} --square-mm {s:g} (the square as measured)",
    ]
    for n, line in enumerate(lines):
        ax.text(bx, by - 6.0 - 4.5 * n, line, fontsize=7, va="top")
    buf = io.BytesIO()
    fig.savefig(buf, format="pdf", metadata={
        "Title": f"Phasecat chessboard {cols}x{rows}, {s:g} mm squares",
        "Subject": f"pattern={cols}x{rows} square_mm={s:g} paper={paper}",
        "Creator": "phasecat chessboard",
    })
    return buf.getvalue()
