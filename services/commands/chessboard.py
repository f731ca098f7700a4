"""Write a printable chessboard for ``phasecat calibrate geometry``: a one-page vector PDF at an exact
physical scale (one square is ``--square-mm`` when printed at 100 %), with a scale bar and the
parameters printed under the board."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from ._output import check_output_path, write_output


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("chessboard", description=__doc__,
                              help="a printable chessboard (PDF) for the geometry calibration")
    p.add_argument("--pdf", required=True, metavar="OUT.pdf", help="the PDF to write")
    p.add_argument("--square-mm", type=float, required=True, help="square size, mm")
    p.add_argument("--cols", type=int, default=11, help="inner corners across (11); squares = cols + 1")
    p.add_argument("--rows", type=int, default=8, help="inner corners down (8); squares = rows + 1")
    p.add_argument("--paper", choices=("a4", "letter"), default="a4", help="paper size (a4)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not str(args.pdf).lower().endswith(".pdf"):
        raise ValueError(f"--pdf {args.pdf!r}: give a file name ending in .pdf")
    check_output_path(args.pdf, option="--pdf")
    # lazy: matplotlib: slow to import, not needed for --help
    from phasecat.pipelines.calibration.target import chessboard_pdf

    target = chessboard_pdf(square_mm=args.square_mm, cols=args.cols, rows=args.rows, paper=args.paper)
    write_output(args.pdf, target.pdf)
    if args.json:
        json.dump({"pdf": str(args.pdf), **target.as_dict()}, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    bw, bh = target.board_mm
    print(f"{args.pdf}: {target.pattern[0]}x{target.pattern[1]} inner corners, {target.square_mm:g} mm squares "
          f"({bw:g} x {bh:g} mm) on {target.paper.upper()} {target.page_mm[0]:g} x {target.page_mm[1]:g} mm")
    print(f"print at 100 % and measure a square; then: phasecat calibrate geometry IMAGE "
          f"--pattern {target.pattern[0]}x{target.pattern[1]} --square-mm {target.square_mm:g}")
    return 0
