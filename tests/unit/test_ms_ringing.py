"""The measured range of a multiple-scattering fit whose curve rings to ≤ 0 next to the spot."""

from __future__ import annotations

import numpy as np

from phasecat.pipelines.extract.ms.fit import after_inner_ringing


def test_inner_ringing_moves_the_start_of_the_measured_range() -> None:
    """Dips ≤ 0 next to the spot with a long positive run beyond: the range restarts one half-period past
    the first crest after the last dip; dips at the outer end, or too little left, are not inner ringing."""
    p = np.array([5.0, 4.0, 2.0, 0.0, 1.0, 3.0, 4.0, 3.5, 3.0] + [2.0 - 0.01 * i for i in range(60)])
    m = np.ones(p.size, bool)
    m[0] = False
    bad = np.nonzero(m & (p <= 0))[0]
    # dip at 3, crest at 6: restart at 6 + (6 − 3) = 9
    assert after_inner_ringing(p, m, bad) == 9
    assert after_inner_ringing(p[::-1].copy(), m[::-1].copy(), p.size - 1 - bad[::-1]) is None
    assert after_inner_ringing(p[:30], m[:30], bad) is None
