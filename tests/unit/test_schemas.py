"""Schemas refuse bad input with a message naming the field and the value."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from phasecat import schemas as s


def _hg_table(g: float = 0.5, n: int = 2001) -> dict:
    mu = np.linspace(1.0, -1.0, n)
    theta = np.arccos(mu)
    p = (1 - g * g) / (4 * math.pi * (1 + g * g - 2 * g * mu) ** 1.5)
    return {"channel": "R", "theta": theta.tolist(), "values": p.tolist(), "g": g}


def test_valid_table_roundtrips_through_json() -> None:
    table = s.PhaseFunctionTable(**_hg_table())
    again = s.PhaseFunctionTable.model_validate_json(table.model_dump_json())
    assert again == table
    assert again.schema_version == s.SCHEMA_VERSION
    assert abs(s.sphere_integral(table.theta_array(), table.values_array()) - 1.0) < 1e-5


@pytest.mark.parametrize(
    ("patch", "needle"),
    [
        ({"values": "nan@3"}, "values[3] must be finite"),
        ({"values": "neg@5"}, "values[5] = -1.0 is negative"),
        ({"theta": "swap@10"}, "theta must be strictly increasing"),
        ({"theta": "big@-1"}, "outside [0, π]"),
        ({"sigma": "short"}, "sigma has 3 samples but theta has 2001"),
        ({"measured": "short"}, "measured has 3 samples"),
        ({"scale": 2.0}, "integrate to 2"),
        ({"channel": "Y"}, "channel"),
        ({"unknown_field": 1}, "unknown_field"),
    ],
)
def test_table_refuses_bad_input(patch: dict, needle: str) -> None:
    data = _hg_table()
    for key, how in patch.items():
        if how == "nan@3":
            data["values"][3] = float("nan")
        elif how == "neg@5":
            data["values"][5] = -1.0
        elif how == "swap@10":
            data["theta"][10], data["theta"][11] = data["theta"][11], data["theta"][10]
        elif how == "big@-1":
            data["theta"][-1] = 3.5
        elif how == "short":
            data[key] = [0.1, 0.2, 0.3] if key == "sigma" else [True, False, True]
        elif key == "scale":
            data["values"] = [v * how for v in data["values"]]
        else:
            data[key] = how
    with pytest.raises(ValidationError) as info:
        s.PhaseFunctionTable(**data)
    assert needle in str(info.value), str(info.value)


def test_four_pi_table_converts_to_unit_sphere() -> None:
    data = _hg_table()
    data["values"] = [4 * math.pi * v for v in data["values"]]
    table = s.PhaseFunctionTable(**data, normalization="four_pi").to_unit_sphere()
    assert abs(s.sphere_integral(table.theta_array(), table.values_array()) - 1.0) < 1e-5


def test_coefficients_refuse_albedo_above_one() -> None:
    with pytest.raises(ValidationError, match=r"sigma_s = 0.2 mm⁻¹ exceeds sigma_t = 0.1"):
        s.ChannelCoefficients(sigma_t=0.1, sigma_s=0.2)
    with pytest.raises(ValidationError, match="sigma_t"):
        s.ChannelCoefficients(sigma_t=-1.0, sigma_s=0.0)


def test_rig_calibration_refuses_negative_depth() -> None:
    with pytest.raises(ValidationError, match="depth_mm"):
        s.RigCalibration(rig_id="rig-a", depth_mm=-5.0, pixel_pitch_mm=0.1)
    with pytest.raises(ValidationError, match="pixel_pitch_mm"):
        s.RigCalibration(rig_id="rig-a", depth_mm=50.0, pixel_pitch_mm=float("inf"))


@pytest.mark.parametrize("slug", ["../etc", "Milk", "a/b", "-milk", "milk-", "", "a" * 65])
def test_medium_slug_cannot_traverse_paths(slug: str) -> None:
    with pytest.raises(ValidationError, match="slug"):
        s.Medium(slug=slug, name="x")


def test_frame_ref_needs_a_real_digest() -> None:
    with pytest.raises(ValidationError, match="sha256"):
        s.FrameRef(sha256="abc", object_key="k", size_bytes=1, rig_id="r", medium="milk", campaign="c")


def _request(**over) -> s.ExtractionRequest:
    frame = s.FrameRef(sha256="a" * 64, object_key="frames/a", size_bytes=10, rig_id="r", medium="milk", campaign="c")
    cal = s.RigCalibration(rig_id="r", depth_mm=50, pixel_pitch_mm=0.1)
    kw = {"frame_set_id": "set-1", "medium": "milk", "campaign": "c", "frames": [frame], "calibration": cal}
    kw.update(over)
    return s.ExtractionRequest(**kw)


def test_result_key_depends_on_inputs_not_on_message_identity() -> None:
    a, b = _request(), _request(frame_set_id="another-id")
    assert a.result_key("1.0") == b.result_key("1.0")
    assert a.result_key("1.0") != a.result_key("1.1")
    c = _request(options=s.ExtractionOptions(method="paper"))
    assert c.result_key("1.0") != a.result_key("1.0")


def test_simulation_result_refuses_ragged_radial_tally() -> None:
    with pytest.raises(ValidationError, match="order1 has 1 bins, r_edges_mm defines 2"):
        s.RadialTally(
            r_edges_mm=[0, 1, 2], order0=[0, 0], order1=[0], order_ms=[0, 0],
            order0_stderr=[0, 0], order1_stderr=[0, 0], order_ms_stderr=[0, 0],
        )


def test_every_message_carries_a_schema_version() -> None:
    for model in s.EXPORTED_MODELS:
        assert "schema_version" in model.model_fields, model.__name__


def test_exported_json_schemas_are_fresh() -> None:
    """`make schemas` must be rerun after a schema change."""
    for name, text in s.json_schemas().items():
        path = s.JSON_DIR / name
        assert path.exists(), f"{path} missing: run `make schemas`"
        assert path.read_text(encoding="utf-8") == text, f"{path} is stale: run `make schemas`"
