"""Argument types shared by the sub-commands: one parser, one error message per kind of value.

Each raises ``argparse.ArgumentTypeError`` (argparse turns it into a usage error naming the option).
"""

from __future__ import annotations

import argparse
from fractions import Fraction
from typing import Any

#: The colour channels, equal to :data:`phasecat.schemas.CHANNELS` (tests/unit/test_phase_spec.py checks it).
#: Spelled out here because importing ``phasecat.schemas`` loads NumPy, which ``phasecat --help`` must not.
CHANNELS: tuple[str, ...] = ("R", "G", "B")


def numbers(text: str, name: str) -> list[float]:
    """Comma-separated finite numbers; fractions allowed (``1/100``); NaN and Inf are not numbers here."""
    try:
        vals = [float(Fraction(part.strip())) for part in text.split(",") if part.strip()]
    except (ValueError, ZeroDivisionError):
        raise argparse.ArgumentTypeError(f"{name}: expected numbers separated by commas, got {text!r}") from None
    return vals


def coefficients(text: str) -> list[float]:
    """σ in mm⁻¹ for R, G, B: one value (every channel) or three; always three values back."""
    vals = numbers(text, "coefficient")
    if len(vals) not in (1, 3):
        raise argparse.ArgumentTypeError(f"expected one value or three (R,G,B), got {text!r}")
    if any(v < 0 for v in vals):
        raise argparse.ArgumentTypeError(f"coefficients must be ≥ 0 mm⁻¹, got {text!r}")
    return vals * 3 if len(vals) == 1 else vals


def channels(text: str) -> list[str]:
    """A comma list of distinct channels among R, G, B."""
    chans = [c.strip().upper() for c in text.split(",") if c.strip()]
    if not chans or any(c not in CHANNELS for c in chans):
        raise argparse.ArgumentTypeError(f"channels must be a comma list of R, G, B, got {text!r}")
    if len(set(chans)) != len(chans):
        raise argparse.ArgumentTypeError(f"channel listed twice in {text!r}")
    return chans


def center(text: str) -> tuple[float, float]:
    """A beam centre ``X,Y`` in pixels."""
    vals = numbers(text, "center")
    if len(vals) != 2:
        raise argparse.ArgumentTypeError(f"center must be X,Y in pixels, got {text!r}")
    return vals[0], vals[1]


def size_type(*, minimum: int, maximum: int, example: str, why: str = "") -> Any:
    """An argparse type for ``WIDTHxHEIGHT`` within [minimum, maximum] on both sides."""

    def parse(text: str) -> tuple[int, int]:
        try:
            w, h = (int(v) for v in text.lower().split("x"))
        except ValueError:
            raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT, e.g. {example}, got {text!r}") from None
        if not (minimum <= w <= maximum and minimum <= h <= maximum):
            raise argparse.ArgumentTypeError(
                f"size must lie between {minimum}x{minimum} and {maximum}x{maximum}{why}, got {text!r}"
            )
        return w, h

    return parse


def port(text: str) -> int:
    """A TCP port, 1–65535 (0 would pick a random one nobody can scrape; above 65535 does not exist)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a TCP port number (1-65535), got {text!r}") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"a TCP port lies between 1 and 65535, got {text!r}")
    return value
