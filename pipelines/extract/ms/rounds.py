"""Progress of the multiple-scattering correction: one :class:`MsRound` per round, and a tqdm bar."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class MsRound:
    """One round of the multiple-scattering correction, as reported to a progress callback.

    ``round``: 1-based; ``max_rounds``: the iteration cap; ``rel_change``: rms relative change of the
    curve over the measured range in this round; ``photons``: photons per trace in this round;
    ``photons_total``: photons traced for this channel so far (the start included)."""

    channel: str
    round: int
    max_rounds: int
    rel_change: float
    photons: int
    photons_total: int


#: A progress callback: called once per round of the multiple-scattering correction.
RoundCallback = Callable[[MsRound], None]


def tqdm_rounds(channel: str, total: int) -> Any:
    """A tqdm bar on stderr for the rounds of one channel.

    Parameters
    ----------
    channel : str
        Channel name ("R", "G" or "B"), shown in the bar's label.
    total : int
        The iteration cap (rounds).

    Returns
    -------
    tuple
        (callback, close): the :data:`RoundCallback` that advances the bar, and the function that closes it.
    """
    import sys

    from tqdm import tqdm

    bar = tqdm(total=total, desc=f"ms correction {channel}", unit="round", file=sys.stderr, leave=False)

    def update(r: MsRound) -> None:
        bar.update(1)
        bar.set_postfix_str(f"Δ {100 * r.rel_change:.2g} %, {r.photons_total / 1e6:.2f} M photons", refresh=True)

    return update, bar.close
