"""Exports read back and resampled match the stored table; Mitsuba 3 loads the tabphase snippet."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest
from fastapi.testclient import TestClient

from phasecat.pipelines.render import tabulate_phase
from phasecat.schemas import Channel
from phasecat.schemas.catalogue import PhaseFunctionVersionPublic
from phasecat.services.catalogue import exports
from phasecat.services.catalogue.api import create_app
from phasecat.services.catalogue.repository import Catalogue
from phasecat.services.catalogue.settings import CatalogueSettings
from phasecat.testing.catalogue import TOKENS, hg_table
from tests.conftest import require

G = 0.8


@pytest.fixture
def version(sqlite_url: str) -> PhaseFunctionVersionPublic:
    cat = Catalogue.from_url(sqlite_url)
    cat.publish("milk", [hg_table(G, "R", n=1441)])
    return cat.get_version("milk", Channel.R, "latest")


def _mu_table(v: PhaseFunctionVersionPublic) -> tuple[np.ndarray, np.ndarray]:
    return np.cos(np.asarray(v.table.theta))[::-1], np.asarray(v.table.values)[::-1]


def test_json_csv_npz_round_trip_exactly(version: PhaseFunctionVersionPublic) -> None:
    again = PhaseFunctionVersionPublic.model_validate_json(exports.to_json(version))
    assert again == version
    csv = exports.read_csv(exports.to_csv(version))
    np.testing.assert_array_equal(csv["theta"], version.table.theta)  # repr() round-trips float64 exactly
    np.testing.assert_array_equal(csv["values"], version.table.values)
    np.testing.assert_array_equal(csv["sigma"], version.table.sigma)
    np.testing.assert_array_equal(csv["measured"], version.table.measured)
    npz = exports.read_npz(exports.to_npz(version))
    np.testing.assert_array_equal(npz["theta"], version.table.theta)
    np.testing.assert_array_equal(npz["values"], version.table.values)
    np.testing.assert_array_equal(npz["measured"], version.table.measured)
    assert float(npz["g"]) == version.table.g
    assert npz["metadata"]["normalization"] == "unit_sphere" and npz["metadata"]["version"] == 1


def test_mitsuba_export_is_the_previews_tabulation(version: PhaseFunctionVersionPublic) -> None:
    """The export's grid is the render worker's (``tabulate_phase``), stated in the header, and resamples back."""
    snippet = exports.to_mitsuba(version)
    values = exports.read_mitsuba(snippet)
    tab = tabulate_phase(exports.phase_model(version), tolerance=exports.MITSUBA_TOLERANCE)
    np.testing.assert_allclose(values, tab.values, rtol=1e-8)
    assert f"grid of {len(values)} points" in snippet.decode() and tab.transport_error <= exports.MITSUBA_TOLERANCE
    mu_grid = np.linspace(-1, 1, len(values))
    mu_t, p_t = _mu_table(version)
    rel = np.abs(np.interp(mu_t, mu_grid, values) / p_t - 1)
    # linear interpolation in μ on the adaptive grid (1 025 points for HG 0.8): measured 2.6e-3 at the peak
    assert rel.max() < 5e-3, f"max relative error {rel.max():.2e} at μ = {mu_t[rel.argmax()]:.6f}"
    assert values[0] < values[-1], "values run from backward (first) to forward (last)"
    fine = exports.read_mitsuba(exports.to_mitsuba(version, n=20001))
    assert len(fine) == 20001
    rel = np.abs(np.interp(mu_t, np.linspace(-1, 1, 20001), fine) / p_t - 1)
    assert rel.max() < 1e-4, f"max relative error {rel.max():.2e} on the 20 001-point grid"


def test_mitsuba_export_truncates_a_peak_too_narrow_for_any_grid(sqlite_url: str) -> None:
    """HG 0.999: the finest grid cannot hold the peak; the header gives the fraction sent straight on."""
    cat = Catalogue.from_url(sqlite_url)
    cat.publish("peaky", [hg_table(0.999)])
    v = cat.get_version("peaky", Channel.R)
    snippet = exports.to_mitsuba(v).decode()
    tab = exports.mitsuba_tabulation(v)
    assert tab.truncated_fraction > 0 and tab.transport_error <= 1e-2
    assert f"fraction {tab.truncated_fraction:.6g}" in snippet and f"grid of {tab.n} points" in snippet


def test_mcx_invcdf_is_monotonic_and_reproduces_the_cdf(version: PhaseFunctionVersionPublic) -> None:
    inv = exports.read_mcx(exports.to_mcx(version))
    assert len(inv) == exports.MCX_DEFAULT_N
    assert inv[0] == -1.0 and inv[-1] == 1.0
    assert np.all(np.diff(inv) >= 0) and np.all(np.abs(inv) <= 1.0)
    model = exports.phase_model(version)
    probe = np.linspace(-1, 1, 2001)
    exact = 1.0 - model.cap_mass(1.0 - probe)  # F(μ) of the interpolant
    err = np.abs(exports.cdf_from_inverse(inv, probe) - exact)
    assert err.max() < 1e-4, f"CDF from invcdf differs by {err.max():.2e}"
    # Midpoints of the table sample μ: their mean is g (HG g = 0.8), to the resolution of 4097 nodes.
    u_mid = 0.5 * (inv[1:] + inv[:-1])
    assert abs(u_mid.mean() - G) < 1e-4, u_mid.mean()


def test_inverse_cdf_is_exact_for_an_exponential_in_mu(sqlite_url: str) -> None:
    # p ∝ exp(kμ) is exact between any nodes under log-linear interpolation in μ:
    # F(μ) = (e^{kμ} − e^{−k}) / (e^{k} − e^{−k}), so F⁻¹(u) = ln(u(e^k − e^{−k}) + e^{−k}) / k.
    k = 3.0
    theta = np.linspace(0.0, math.pi, 61)
    p = np.exp(k * np.cos(theta)) / (2 * math.pi * (math.exp(k) - math.exp(-k)) / k)
    from phasecat.schemas import PhaseFunctionTable

    table = PhaseFunctionTable(channel="R", theta=theta.tolist(), values=p.tolist(), g=1 / math.tanh(k) - 1 / k)
    cat = Catalogue.from_url(sqlite_url)
    cat.publish("expo", [table])
    inv = exports.inverse_cdf(cat.get_version("expo", Channel.R), 101)
    u = np.linspace(0, 1, 101)
    np.testing.assert_allclose(inv, np.log(u * (math.exp(k) - math.exp(-k)) + math.exp(-k)) / k, atol=1e-12)


def _load_mitsuba():  # type: ignore[no-untyped-def]
    try:
        import mitsuba as mi
    except ImportError:
        mi = None
    require(mi is not None, "the mitsuba package is not installed (pip install mitsuba)")
    mi.set_variant("scalar_rgb")
    return mi


def test_mitsuba_loads_the_snippet_and_agrees_with_its_own_hg(version: PhaseFunctionVersionPublic) -> None:
    """Mitsuba's tabphase built from our export matches HG g=0.8 within 1e-3 (measured 4.3e-4 on the
    adaptive 1 025-point grid the previews use) at 1°…179°."""
    mi = _load_mitsuba()
    snippet = exports.to_mitsuba(version).decode()
    scene_xml = (
        '<scene version="3.0.0"><medium type="homogeneous" id="liquid">'
        '<float name="sigma_t" value="0.2"/><rgb name="albedo" value="0.95"/>'
        f"{snippet}</medium></scene>"
    )
    scene = mi.load_string(scene_xml)
    assert scene is not None
    values = exports.read_mitsuba(snippet.encode())
    tab = mi.load_dict({"type": "tabphase", "values": ", ".join(f"{v:.9g}" for v in values)})
    hg = mi.load_dict({"type": "hg", "g": G})
    ctx = mi.PhaseFunctionContext()
    mei = mi.MediumInteraction3f()
    mei.wi = mi.Vector3f(0, 0, 1)
    mei.sh_frame = mi.Frame3f(mei.wi)
    worst = 0.0
    for theta_s in np.radians([1, 5, 10, 20, 40, 60, 90, 120, 150, 179]):
        # Mitsuba's wi points back along the incoming ray: scattering angle θs means wo at π − θs from wi.
        a = math.pi - theta_s
        wo = mi.Vector3f(math.sin(a), 0.0, math.cos(a))
        p_tab = float(tab.eval_pdf(ctx, mei, wo)[1])
        p_hg = float(hg.eval_pdf(ctx, mei, wo)[1])
        p_ref = (1 - G * G) / (4 * math.pi * (1 + G * G - 2 * G * math.cos(theta_s)) ** 1.5)
        assert abs(p_hg / p_ref - 1) < 1e-4, "our HG formula and Mitsuba's hg agree"
        worst = max(worst, abs(p_tab / p_ref - 1))
    assert worst < 1e-3, f"tabphase from the export deviates {worst:.2e} from HG g={G}"


@pytest.fixture
def client(sqlite_url: str) -> Iterator[TestClient]:
    Catalogue.from_url(sqlite_url).publish("milk", [hg_table(G, "R"), hg_table(0.7, "G")])
    with TestClient(create_app(CatalogueSettings(database_url=sqlite_url, api_tokens=TOKENS))) as c:
        yield c


@pytest.mark.parametrize("fmt", sorted(exports.FORMATS))
def test_export_endpoint_serves_files(client: TestClient, fmt: str) -> None:
    r = client.get("/api/v1/media/milk/phase-functions/G/export", params={"format": fmt, "version": "1"})
    assert r.status_code == 200
    assert r.headers["content-type"].startswith(exports.FORMATS[fmt][0].split(";")[0])
    assert f'filename="milk_G_v1.{exports.FORMATS[fmt][1]}"' in r.headers["content-disposition"]
    v = client.get("/api/v1/media/milk/phase-functions/G/versions/1").json()
    assert r.content == exports.render(PhaseFunctionVersionPublic.model_validate(v), fmt)


def test_export_grid_size_is_bounded(client: TestClient) -> None:
    r = client.get("/api/v1/media/milk/phase-functions/R/export", params={"format": "mitsuba", "n": 257})
    assert r.status_code == 200 and len(exports.read_mitsuba(r.content)) == 257
    assert client.get("/api/v1/media/milk/phase-functions/R/export", params={"format": "mcx", "n": 1}).status_code == 422
    assert client.get("/api/v1/media/milk/phase-functions/R/export", params={"format": "xls"}).status_code == 422


def test_plot_images_are_png(client: TestClient) -> None:
    for url in ("/api/v1/media/milk/plot.png", "/api/v1/media/milk/phase-functions/R/plot.png?version=1"):
        r = client.get(url)
        assert r.status_code == 200 and r.headers["content-type"] == "image/png"
        assert r.content[:8] == b"\x89PNG\r\n\x1a\n" and len(r.content) > 20_000
