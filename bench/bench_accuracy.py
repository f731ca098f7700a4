"""Accuracy of the models themselves: normalisation on peak-refined grids, E1 against the direct depth
integral, and the paper's Eq. 6 limit.  Writes docs/benchmarks/accuracy.md (the text of
``python -m bench.accuracy_report``)."""

from __future__ import annotations

import sys
from pathlib import Path

from bench.accuracy_report import e1_agreement, eq6_limit, normalisation_table

OUT = Path(__file__).resolve().parent.parent / "docs" / "benchmarks" / "accuracy.md"


def main() -> int:
    lines = normalisation_table() + [""]
    e1_lines, _ = e1_agreement()
    lines += e1_lines + [""] + eq6_limit()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(
        "## Model accuracy (`python -m bench.accuracy_report`)\n\n"
        "Phase-function normalisation on the forward-peak-refined grids (a uniform θ grid of the same size "
        "for comparison), the exact single-scattering E1(r) against a direct numerical integral over depth, "
        "and E1 against the paper's small-angle Eq. 6 in the thin limit.\n\n```\n" + "\n".join(lines) + "\n```\n",
        encoding="utf-8",
    )
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
