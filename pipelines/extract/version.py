"""The extraction algorithm's version, stamped on every table and result it makes."""

from __future__ import annotations

# 1.3.0: the fill joins the beam-normalised data without a step, its σ continuous at the ends; the gain from the
# frames when none is given; with the correction off, its predicted bias in σ (ms_uncorrected)
# 1.4.0: the MS fit's path traces force a second scattering, a scout trace then the final count at once (paths joined)
ALGORITHM_VERSION = "extract-1.4.0"
