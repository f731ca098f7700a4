"""The one phase coercer (``coerce_phase``, ``phase_per_channel``) and the one channel constant."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from phasecat import schemas
from phasecat.pipelines import api
from phasecat.pipelines.phase import (
    CHANNEL_WAVELENGTHS_NM,
    CHANNELS,
    HenyeyGreenstein,
    MiePhase,
    TabulatedPhase,
    TwoLobeHG,
    coerce_phase,
    parse_phase_spec,
    phase_grid,
    phase_per_channel,
)
from phasecat.services.commands import _argtypes


def _hg_table(g: float) -> dict[str, list[float]]:
    theta = phase_grid(g, 257)
    return {"theta": theta.tolist(), "values": HenyeyGreenstein(g).pdf(theta).tolist()}


# --------------------------------------------------------------------------------------------
# CHANNELS
# --------------------------------------------------------------------------------------------


def test_channels_come_from_the_channel_enum() -> None:
    assert CHANNELS == schemas.CHANNELS == ("R", "G", "B")
    assert CHANNELS == tuple(c.value for c in schemas.Channel)
    assert set(CHANNEL_WAVELENGTHS_NM) == set(CHANNELS)


def test_the_import_light_copies_equal_the_constant() -> None:
    """``import phasecat`` and ``phasecat --help`` spell the tuple out (no NumPy); it must not drift."""
    assert api._CHANNELS == CHANNELS
    assert _argtypes.CHANNELS == CHANNELS


# --------------------------------------------------------------------------------------------
# coerce_phase: each kind
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("spec, cls", [("hg:0.9", HenyeyGreenstein), ("2hg:0.8,0.9,-0.3", TwoLobeHG),
                                       ("mie:d=0.5um,m=1.1,wl=550nm", MiePhase)])
def test_a_text_spec_is_parsed(spec: str, cls: type) -> None:
    model = coerce_phase(spec)
    assert isinstance(model, cls)
    assert model == parse_phase_spec(spec)


def test_a_mie_spec_without_wavelength_takes_the_channel_wavelength() -> None:
    model = coerce_phase("mie:d=0.5um,m=1.1", "B")
    assert isinstance(model, MiePhase)
    assert model.wavelength_nm == CHANNEL_WAVELENGTHS_NM["B"]


def test_a_table_file_spec(tmp_path: Path) -> None:
    (tmp_path / "p.json").write_text(json.dumps(_hg_table(0.7)))
    model = coerce_phase("table:p.json", base_dir=tmp_path)
    assert isinstance(model, TabulatedPhase)
    assert model.mean_cosine() == pytest.approx(0.7, abs=1e-4)


def test_a_per_channel_table_file_gives_each_channel_its_table(tmp_path: Path) -> None:
    (tmp_path / "rgb.json").write_text(json.dumps({"R": _hg_table(0.5), "G": _hg_table(0.6), "B": _hg_table(0.7)}))
    models = phase_per_channel(f"table:{tmp_path / 'rgb.json'}")
    assert [round(m.mean_cosine(), 3) for m in models.values()] == [0.5, 0.6, 0.7]


def test_a_model_is_returned_unchanged() -> None:
    model = TwoLobeHG(0.7, 0.9, -0.2)
    assert coerce_phase(model) is model
    assert coerce_phase(model, "R") is model


def test_a_mapping_with_theta_and_values_becomes_a_table() -> None:
    table = _hg_table(0.8)
    model = coerce_phase(table)
    assert isinstance(model, TabulatedPhase)
    assert model == TabulatedPhase(table["theta"], table["values"])


def test_a_phase_function_table_record_becomes_a_table() -> None:
    table = _hg_table(0.8)
    record = schemas.PhaseFunctionTable(channel="G", theta=table["theta"], values=table["values"], g=0.8)
    model = coerce_phase(record)
    assert isinstance(model, TabulatedPhase)
    np.testing.assert_array_equal(model.theta, np.asarray(table["theta"]))
    assert model.mean_cosine() == pytest.approx(0.8, abs=1e-4)


def test_a_per_channel_mapping_picks_the_channel() -> None:
    phase = {"R": "hg:0.5", "G": HenyeyGreenstein(0.6), "B": _hg_table(0.7)}
    assert coerce_phase(phase, "R") == HenyeyGreenstein(0.5)
    assert coerce_phase(phase, "G") is phase["G"]
    assert isinstance(coerce_phase(phase, "B"), TabulatedPhase)


def test_channel_enum_keys_and_channels_work() -> None:
    phase = {schemas.Channel.R: "hg:0.1", schemas.Channel.G: "hg:0.2", schemas.Channel.B: "hg:0.3"}
    assert coerce_phase(phase, "G") == HenyeyGreenstein(0.2)
    assert coerce_phase(phase, schemas.Channel.B) == HenyeyGreenstein(0.3)


# --------------------------------------------------------------------------------------------
# phase_per_channel
# --------------------------------------------------------------------------------------------


def test_one_spec_for_every_channel_is_read_per_channel() -> None:
    models = phase_per_channel("mie:d=0.5um,m=1.1")
    assert list(models) == list(CHANNELS)
    assert [m.wavelength_nm for m in models.values()] == [CHANNEL_WAVELENGTHS_NM[c] for c in CHANNELS]


def test_one_model_serves_every_channel() -> None:
    model = HenyeyGreenstein(0.9)
    models = phase_per_channel(model, ["G", "B"])
    assert list(models) == ["G", "B"]
    assert all(m is model for m in models.values())


def test_a_per_channel_mapping_keeps_the_order_of_channels() -> None:
    models = phase_per_channel({"B": "hg:0.3", "G": "hg:0.2", "R": "hg:0.1", "extra": "ignored"})
    assert list(models) == ["R", "G", "B"]
    assert [m.mean_cosine() for m in models.values()] == [0.1, 0.2, 0.3]


def test_a_mapping_missing_channels_names_them() -> None:
    with pytest.raises(ValueError, match=r"phase has no model for channel\(s\) \['G', 'B'\]"):
        phase_per_channel({"R": "hg:0.5"})


# --------------------------------------------------------------------------------------------
# errors name the bad value
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("spec, match", [
    ("hg:1.5", r"g = 1\.5"),
    ("2hg:0.5,0.9", r"'0\.5,0\.9'"),
    ("banana:1", r"unknown kind 'banana'"),
    ("hg", r"'hg' has no 'kind:' prefix"),
    ("mie:d=1um,m=1.1,q=3", r"unknown key\(s\) \['q'\]"),
    ("mie:d=1um,m=1.1", r"missing wl="),
    ("table:nowhere.csv", r"'nowhere\.csv' does not exist"),
])
def test_a_bad_spec_names_the_bad_value(spec: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        coerce_phase(spec)


def test_a_bad_channel_is_named() -> None:
    with pytest.raises(ValueError, match=r"channel = 'X' is not one of R, G, B"):
        coerce_phase("hg:0.5", "X")


def test_a_value_of_no_known_form_is_named() -> None:
    with pytest.raises(ValueError, match=r"media\['R'\] = 42 \(of type int\) is neither a phase model"):
        coerce_phase(42, "R", name="media['R']")
    with pytest.raises(ValueError, match=r"phase\['G'\] = 0\.5 \(of type float\)"):
        phase_per_channel({"R": "hg:0.1", "G": 0.5, "B": "hg:0.3"})


def test_a_per_channel_mapping_without_a_channel_says_so() -> None:
    with pytest.raises(ValueError, match=r"holds one phase per channel \(\['B', 'G', 'R'\]\); say which channel"):
        coerce_phase({"R": "hg:0.1", "G": "hg:0.2", "B": "hg:0.3"})
    with pytest.raises(ValueError, match=r"has no model for channel 'B' \(has \['R'\]\)"):
        coerce_phase({"R": "hg:0.1"}, "B")


def test_a_bad_table_mapping_names_the_missing_key() -> None:
    with pytest.raises(ValueError, match=r"missing the key 'values'"):
        coerce_phase({"theta": [0.0, math.pi]})
