"""The renderer export: JSON and CSV read back, and the Mitsuba scene file renders in Mitsuba 3 with one
medium per channel — a more forward-scattering channel is brighter in transmission."""

from __future__ import annotations

import math

import numpy as np
import pytest

from phasecat.pipelines.phase import HenyeyGreenstein
from phasecat.pipelines.render import _mi
from phasecat.pipelines.render.export import (
    export_csv,
    export_json,
    export_mitsuba_xml,
    mitsuba_media,
    read_export_csv,
    read_export_json,
    renderer_export,
)

G = {"R": 0.9, "G": 0.5, "B": 0.0}


def _doc(dilution: float | None = 10.0) -> dict:
    theta = np.radians(np.linspace(0.0, 180.0, 721))
    tables = {c: {"theta": theta, "values": HenyeyGreenstein(g).pdf(theta)} for c, g in G.items()}
    # measured on a 1:10 sample: σt 0.05, σs 0.045 mm⁻¹ → the liquid 0.5, 0.45 mm⁻¹
    return renderer_export({c: (t, 0.05, 0.045) for c, t in tables.items()}, dilution=dilution, medium="test-milk",
                           versions={"R": 1, "G": 2, "B": 3})


def test_json_and_csv_carry_both_concentrations_and_the_tables() -> None:
    doc = _doc()
    back = read_export_json(export_json(doc))
    assert back["dilution"] == 10.0 and back["dilution_stated"]
    for c in G:
        ch = back["channels"][c]
        assert ch["sigma_t_measured"] == pytest.approx(0.05) and ch["sigma_t"] == pytest.approx(0.5)
        assert ch["sigma_s"] == pytest.approx(0.45) and ch["g"] == pytest.approx(G[c], abs=2e-3)
    table = read_export_csv(export_csv(doc))
    assert table["theta_deg"][0] == 0.0 and table["theta_deg"][-1] == pytest.approx(180.0)
    for c, g in G.items():
        mu = np.cos(np.radians(table["theta_deg"]))
        # the table integrates to 1 over the sphere and keeps its mean cosine
        mass = 2 * math.pi * abs(np.trapezoid(table["p"][c], mu))
        assert mass == pytest.approx(1.0, rel=2e-3)
        # the stored samples, renormalised by the interpolant's exact mass (a constant factor)
        ratio = table["p"][c] / HenyeyGreenstein(g).pdf(np.radians(table["theta_deg"]))
        assert np.ptp(ratio) < 1e-8 and ratio[0] == pytest.approx(1.0, rel=1e-3)
    assert table["header"]["sigma_t"]["B"] == pytest.approx(0.5) and table["header"]["sigma_s_measured"]["R"] == 0.045
    assert not doc["same_phase_function"]


def test_no_dilution_stated_means_as_measured_and_bad_input_is_named() -> None:
    doc = _doc(None)
    assert doc["dilution"] == 1.0 and not doc["dilution_stated"]
    assert doc["channels"]["G"]["sigma_t"] == doc["channels"]["G"]["sigma_t_measured"]
    with pytest.raises(ValueError, match=r"dilution = 0.5 must be a factor ≥ 1"):
        _doc(0.5)
    with pytest.raises(ValueError, match=r"channels: \['B'\] are missing"):
        renderer_export({"R": ("hg:0.5", 1, 0.5), "G": ("hg:0.5", 1, 0.5)}, dilution=None, medium="x")


def _transmission_scene(mi, medium_xml_or_ref: str) -> str:
    # a 4 mm slab (optical thickness 2 at the liquid's σt = 0.5 mm⁻¹) in front of a uniform light, index-matched
    return f"""
    <integrator type="volpath"><integer name="max_depth" value="64"/></integrator>
    <sensor type="orthographic">
        <transform name="to_world"><lookat origin="0, 0, 10" target="0, 0, 0" up="0, 1, 0"/><scale value="2"/></transform>
        <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/>
            <string name="pixel_format" value="rgb"/></film>
        <sampler type="independent"><integer name="sample_count" value="256"/></sampler>
    </sensor>
    <shape type="cube">
        <transform name="to_world"><scale value="40, 40, 2"/></transform>
        <bsdf type="null"/>
        {medium_xml_or_ref}
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><translate value="0, 0, -5"/><scale value="100"/></transform>
        <emitter type="area"><rgb name="radiance" value="1, 1, 1"/></emitter>
    </shape>"""


def test_the_mitsuba_export_renders_one_medium_per_channel() -> None:
    mi = _mi()
    xml = export_mitsuba_xml(_doc()).decode("utf-8")
    assert xml.count('<medium type="homogeneous"') == 3 and 'id="test_milk_R"' in xml
    out = {}
    for c in G:
        scene_text = xml.replace("</scene>", _transmission_scene(mi, f'<ref name="interior" id="test_milk_{c}"/>')
                                 + "\n</scene>")
        img = np.asarray(mi.render(mi.load_string(scene_text), seed=1), dtype=np.float64)[..., :3]
        assert np.all(np.isfinite(img)) and img.mean() > 0.01, f"channel {c}: black or not finite"
        out[c] = float(img[..., "RGB".index(c)].mean())
    # same σt, σs: the more forward the phase function, the more light gets through
    assert out["R"] > out["G"] > out["B"], out
    assert out["R"] < 1.0, "the slab takes light away"

    # the dicts for load_dict are the same media
    media = mitsuba_media(_doc())
    assert media["G"]["sigma_t"] == pytest.approx(0.5) and media["G"]["albedo"] == pytest.approx(0.9)
    scene = mi.load_string("<scene version='3.0.0'>" + _transmission_scene(mi, "") + "</scene>")
    assert scene is not None
