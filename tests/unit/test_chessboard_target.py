"""The printable chessboard: the PDF's page is the paper's size and one square is exactly --square-mm
(read back from the page's drawing operators with pypdf), with the parameters printed on the sheet."""

from __future__ import annotations

import json
from pathlib import Path

import pypdf
import pytest
from pypdf.generic import ContentStream

from phasecat.pipelines.calibration.target import PAPER_MM, chessboard_pdf
from phasecat.services.cli import main

PT_PER_MM = 72.0 / 25.4


def _filled_squares(path: Path) -> tuple[tuple[float, float], list[tuple[float, float, float, float]]]:
    """Page size (mm) and every filled four-corner path on the page as (x0, y0, w, h) in mm."""
    reader = pypdf.PdfReader(str(path))
    (page,) = reader.pages
    box = page.mediabox
    ops = ContentStream(page.get_contents(), reader).operations
    shapes, current = [], []
    for operands, op in ops:
        if op == b"m":
            current = [tuple(float(v) for v in operands)]
        elif op == b"l":
            current.append(tuple(float(v) for v in operands))
        elif op == b"f" and len(current) == 4:
            xs, ys = [p[0] for p in current], [p[1] for p in current]
            shapes.append(((min(xs)) / PT_PER_MM, min(ys) / PT_PER_MM, (max(xs) - min(xs)) / PT_PER_MM,
                           (max(ys) - min(ys)) / PT_PER_MM))
    return (float(box.width) / PT_PER_MM, float(box.height) / PT_PER_MM), shapes


@pytest.mark.parametrize("paper,square,cols,rows", [("a4", 15.0, 11, 8), ("letter", 12.5, 9, 6), ("a4", 3.8, 11, 8)])
def test_pdf_page_and_squares_at_scale(tmp_path: Path, paper: str, square: float, cols: int, rows: int,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "board.pdf"
    assert main(["chessboard", "--pdf", str(out), "--square-mm", str(square), "--cols", str(cols),
                 "--rows", str(rows), "--paper", paper]) == 0
    assert f"--pattern {cols}x{rows} --square-mm {square:g}" in capsys.readouterr().out
    (w, h), shapes = _filled_squares(out)
    assert sorted((w, h)) == pytest.approx(sorted(PAPER_MM[paper]), abs=0.01)
    squares = [s for s in shapes if abs(s[2] - square) < 0.5 and abs(s[3] - square) < 0.5]
    # black squares of a (cols+1) x (rows+1) board, exactly square_mm each
    assert len(squares) == ((cols + 1) * (rows + 1) + 1) // 2
    for _, _, sw, sh in squares:
        assert sw == pytest.approx(square, abs=1e-4) and sh == pytest.approx(square, abs=1e-4)
    x0, y0 = min(s[0] for s in squares), min(s[1] for s in squares)
    x1, y1 = max(s[0] + s[2] for s in squares), max(s[1] + s[3] for s in squares)
    assert (x1 - x0, y1 - y0) == pytest.approx(((cols + 1) * square, (rows + 1) * square), abs=1e-3)
    assert 10 <= x0 and x1 <= w - 10 and 10 <= y0 and y1 <= h - 10, "the board reaches the printer's margin"
    text = pypdf.PdfReader(str(out)).pages[0].extract_text()
    assert f"square {square:g} mm" in text and "100 %" in text and " mm" in text
    meta = pypdf.PdfReader(str(out)).metadata
    assert meta is not None and f"square_mm={square:g}" in str(meta.subject)


def test_scale_bar_length(tmp_path: Path) -> None:
    target = chessboard_pdf(square_mm=15.0)
    (tmp_path / "b.pdf").write_bytes(target.pdf)
    reader = pypdf.PdfReader(str(tmp_path / "b.pdf"))
    ops = ContentStream(reader.pages[0].get_contents(), reader).operations
    strokes = []
    for i in range(len(ops) - 2):
        if ops[i][1] == b"m" and ops[i + 1][1] == b"l" and ops[i + 2][1] == b"S":
            (ax, ay), (bx, by) = ([float(v) for v in ops[i][0]], [float(v) for v in ops[i + 1][0]])
            if abs(ay - by) < 1e-6:
                strokes.append(abs(bx - ax) / PT_PER_MM)
    assert max(strokes) == pytest.approx(target.scale_bar_mm, abs=1e-3) and target.scale_bar_mm == 100.0


def test_refusals_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["chessboard", "--pdf", str(tmp_path / "x.pdf"), "--square-mm", "40"]) == 2
    err = capsys.readouterr().err
    assert "does not fit A4 paper with its margins; the largest square that fits is" in err, err
    largest = float(err.rsplit(" is ", 1)[1].split()[0])
    for argv, message in (
        (["--square-mm", "-1"], "square_mm must be a positive number"),
        (["--square-mm", "10", "--cols", "8", "--rows", "8"], "must differ"),
    ):
        assert main(["chessboard", "--pdf", str(tmp_path / "x.pdf"), *argv]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
    assert not (tmp_path / "x.pdf").exists()
    assert main(["chessboard", "--pdf", str(tmp_path / "x.png"), "--square-mm", "10"]) == 2
    capsys.readouterr()
    # the largest square named in the refusal fits, and 1 mm more does not
    assert main(["chessboard", "--pdf", str(tmp_path / "ok.pdf"), "--square-mm", str(largest), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["pattern"] == "11x8"
    with pytest.raises(ValueError, match="does not fit"):
        chessboard_pdf(square_mm=largest + 1.0)
