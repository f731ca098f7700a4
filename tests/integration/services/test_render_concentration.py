"""The render worker shows the liquid, not the diluted sample: the dilution the measurement conditions
state is undone (σt, σs × D) unless the request names a concentration; the path depth comes from the
energy budget; ``hg_comparison`` stores the labelled measured-vs-HG side-by-side."""

from __future__ import annotations

import argparse
import io
import json
from pathlib import Path

import pytest
from PIL import Image

from phasecat.pipelines.phase import HenyeyGreenstein, phase_grid
from phasecat.schemas import Channel, ChannelCoefficients, MediumCreate, PhaseFunctionTable, RenderRequest
from phasecat.schemas.records import MeasurementConditions, Provenance
from phasecat.services.catalogue.repository import Catalogue
from phasecat.services.stores import LocalStore
from phasecat.services.usecases.render import run_render

SMALL = {"width": 16, "height": 16, "samples": 2, "scene": "sphere"}


def _table(channel: str, g: float, dilution: float | None) -> PhaseFunctionTable:
    theta = phase_grid(g, 401)
    prov = Provenance(source="extraction", conditions={"dilution": dilution}) if dilution else None
    return PhaseFunctionTable(channel=Channel(channel), theta=theta.tolist(),
                              values=HenyeyGreenstein(g).pdf(theta).tolist(), g=g, provenance=prov)


def _catalogue(url: str, *, medium_dilution: float | None, table_dilution: float | None = None) -> Catalogue:
    cat = Catalogue.from_url(url)
    coeffs = {c: ChannelCoefficients(sigma_t=0.02, sigma_s=0.018) for c in Channel}
    conditions = MeasurementConditions(dilution=medium_dilution) if medium_dilution else None
    cat.upsert_medium("milk", MediumCreate(name="Milk", coefficients=coeffs, conditions=conditions))
    cat.publish("milk", [_table(c, g, table_dilution) for c, g in (("R", 0.8), ("G", 0.85), ("B", 0.9))])
    return cat


def _described(png: bytes) -> dict:
    return json.loads(Image.open(io.BytesIO(png)).text["Description"])


def test_the_medium_s_dilution_is_undone_unless_a_concentration_is_asked(tmp_path: Path) -> None:
    cat = _catalogue(f"sqlite:///{tmp_path}/cat.sqlite", medium_dilution=50)
    store = LocalStore(tmp_path / "objects")
    res = run_render(RenderRequest(medium="milk", **SMALL), store=store, catalogue=cat)
    assert res.concentration == 50 and any("diluted 1:50" in n for n in res.notes), res.notes
    assert res.coefficients[Channel.G].sigma_t == 0.02, "the result keeps the measured coefficients"
    shown = _described(store.get_bytes(res.image_key))
    assert shown["concentration"] == 50 and shown["channels"]["G"]["sigma_t"] == 1.0, "0.02 × 50 mm⁻¹ rendered"
    assert res.max_depth is not None and res.max_depth > 8 and any("energy budget" in n for n in res.notes)

    as_measured = run_render(RenderRequest(medium="milk", concentration=1.0, **SMALL), store=store, catalogue=cat)
    assert as_measured.concentration == 1.0 and as_measured.result_key != res.result_key
    assert _described(store.get_bytes(as_measured.image_key))["channels"]["G"]["sigma_t"] == 0.02
    # the dense liquid needs longer paths than its sample
    assert as_measured.max_depth is not None and as_measured.max_depth < res.max_depth


def test_the_versions_provenance_gives_the_dilution_when_the_medium_does_not(tmp_path: Path) -> None:
    cat = _catalogue(f"sqlite:///{tmp_path}/cat.sqlite", medium_dilution=None, table_dilution=20)
    res = run_render(RenderRequest(medium="milk", **SMALL), store=LocalStore(tmp_path / "objects"), catalogue=cat)
    assert res.concentration == 20
    none = _catalogue(f"sqlite:///{tmp_path}/none.sqlite", medium_dilution=None)
    plain = run_render(RenderRequest(medium="milk", **SMALL), store=LocalStore(tmp_path / "o2"), catalogue=none)
    assert plain.concentration == 1.0 and not any("diluted" in n for n in plain.notes)


def test_the_hg_comparison_is_stored_beside_the_preview(tmp_path: Path) -> None:
    cat = _catalogue(f"sqlite:///{tmp_path}/cat.sqlite", medium_dilution=10)
    store = LocalStore(tmp_path / "objects")
    req = RenderRequest(medium="milk", hg_comparison=True, width=32, height=32, samples=1, scene="sphere")
    res = run_render(req, store=store, catalogue=cat)
    assert res.comparison_key and res.comparison_key != res.image_key
    img = Image.open(io.BytesIO(store.get_verified(res.comparison_key, res.comparison_sha256)))
    assert img.size == (2 * 16 + 4, 16 + 36), "two half-size panels, a gap and the label band"
    assert "Henyey-Greenstein" in img.text["Description"]
    again = run_render(req, store=store, catalogue=cat)
    assert again.comparison_key == res.comparison_key, "stored once, reused"


def test_phasecat_render_medium_shows_the_liquid_and_submits_no_double_scale(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from phasecat.services.cli import main
    from phasecat.services.commands import render as render_command
    from phasecat.services.config import get_settings

    url = f"sqlite:///{tmp_path}/cat.sqlite"
    _catalogue(url, medium_dilution=50)
    monkeypatch.setenv("PHASECAT_DATABASE_URL", url)
    monkeypatch.setenv("PHASECAT_DATA_DIR", str(tmp_path / "data"))
    get_settings.cache_clear()
    out = tmp_path / "milk.png"
    try:
        rc = main(["render", "--medium", "milk", "--size", "16x16", "--samples", "1", "--scene", "sphere",
                   "--json", "--no-progress", "--out", str(out)])
        summary = json.loads(capsys.readouterr().out)
    finally:
        get_settings.cache_clear()
    assert rc == 0 and summary["concentration"] == 50
    assert _described(out.read_bytes())["channels"]["G"]["sigma_t"] == 1.0
    # what --submit sends: the concentration asked for, not folded into the density scale (the worker would
    # otherwise undo the dilution a second time)
    req = render_command._request(_parsed(["render", "--medium", "milk", "--concentration", "4",
                                           "--density-scale", "2", "--out", str(out)]))
    assert req.concentration == 4 and req.density_scale == 2


def _parsed(argv: list[str]) -> argparse.Namespace:
    from phasecat.services.cli import build_parser

    return build_parser().parse_args(argv)
