"""The argument types every sub-command shares."""

from __future__ import annotations

import argparse

import pytest

from phasecat.services.commands import _argtypes as a


def test_coefficients_expand_one_value_and_refuse_bad_ones() -> None:
    assert a.coefficients("0.01") == [0.01, 0.01, 0.01]
    assert a.coefficients("0.1,0.2,0.3") == [0.1, 0.2, 0.3]
    for bad, needle in (("0.1,0.2", "one value or three"), ("-1", "≥ 0"), ("x", "expected numbers"),
                        ("nan", "expected numbers"), ("inf", "expected numbers")):
        with pytest.raises(argparse.ArgumentTypeError, match=needle):
            a.coefficients(bad)


def test_numbers_take_fractions() -> None:
    assert a.numbers("1/100, 1/25", "exposures") == [0.01, 0.04]


def test_channels_center_and_size() -> None:
    assert a.channels("g,R") == ["G", "R"]
    with pytest.raises(argparse.ArgumentTypeError, match="listed twice"):
        a.channels("G,G")
    with pytest.raises(argparse.ArgumentTypeError, match="R, G, B"):
        a.channels("Y")
    assert a.center("611.4,388.2") == (611.4, 388.2)
    size = a.size_type(minimum=22, maximum=4096, example="1200x800")
    assert size("1200x800") == (1200, 800)
    with pytest.raises(argparse.ArgumentTypeError, match="between 22x22 and 4096x4096"):
        size("10x10")
