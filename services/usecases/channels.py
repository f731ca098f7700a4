"""Which channel's table stands in for a channel that has none (:func:`stand_in`).

A medium measured in fewer than three channels is still rendered in colour: the missing channel borrows
its nearest neighbour's table (G for R and B).  The catalogue's render (:mod:`.render`) and
``phasecat render --extraction`` choose the same way.  This module needs nothing but the schemas, so a
command can use it without the pipeline's extras.
"""

from __future__ import annotations

from collections.abc import Container

from phasecat.schemas import Channel

#: which channel's table stands in for a channel the medium has no table of, nearest first
FALLBACK_CHANNELS: dict[Channel, tuple[Channel, ...]] = {
    Channel.R: (Channel.G, Channel.B),
    Channel.G: (Channel.R, Channel.B),
    Channel.B: (Channel.G, Channel.R),
}


def stand_in(channel: Channel, present: Container[str]) -> Channel:
    """``channel`` itself when it is ``present``, else the nearest channel that is."""
    return channel if channel in present else next(c for c in FALLBACK_CHANNELS[channel] if c in present)
