"""Phase-function models: normalisation, mean cosine, sampling tables, Mie, specs and fits."""

from __future__ import annotations

import json
import math

import miepython
import numpy as np
import pytest
from scipy.integrate import quad
from scipy.stats import chisquare

from phasecat.pipelines.phase import (
    CHANNEL_WAVELENGTHS_NM,
    HenyeyGreenstein,
    MiePhase,
    PhaseModel,
    TabulatedPhase,
    TwoLobeHG,
    fit_best,
    fit_hg,
    fit_two_lobe_hg,
    grid_for,
    mie_rgb,
    parse_phase_spec,
    phase_grid,
)
from phasecat.schemas.phase import sphere_integral

HG_GS = [-0.99, 0.0, 0.5, 0.9, 0.99, 0.999]
NORM_TOL = 1e-6


@pytest.fixture(scope="module")
def mie_mono() -> MiePhase:
    return MiePhase(1.2, 550.0, 1.0)


@pytest.fixture(scope="module")
def mie_poly() -> MiePhase:
    return MiePhase(1.1, 540.0, 0.8, sigma_ln=0.3)


# ---------------------------------------------------------------------------- normalisation


@pytest.mark.parametrize("g", HG_GS)
def test_hg_normalisation_on_phase_grid(g: float) -> None:
    th = phase_grid(g)
    p = HenyeyGreenstein(g).pdf(th)
    trap = sphere_integral(th, p)  # trapezoid rule in μ, as consumers (and Mitsuba) integrate
    assert abs(trap - 1.0) < NORM_TOL, f"trapezoid ∫p dω − 1 = {trap - 1:.3e} (tol {NORM_TOL})"
    table = TabulatedPhase(th, p)
    assert abs(table.normalization_factor - 1.0) < NORM_TOL, (
        f"interpolant ∫p dω − 1 = {table.normalization_factor - 1:.3e} (tol {NORM_TOL})"
    )


def test_uniform_grid_cannot_normalise_a_sharp_peak() -> None:
    th = np.linspace(0.0, math.pi, 8193)  # same size as the default refined grid
    err = abs(sphere_integral(th, HenyeyGreenstein(0.999).pdf(th)) - 1.0)
    assert err > 1e-3, f"a uniform grid was expected to fail at g = 0.999 (error {err:.2e})"


@pytest.mark.parametrize(
    "model", [TwoLobeHG(0.8, 0.95, -0.3), TwoLobeHG(0.5, 0.999, 0.2), TwoLobeHG(1.0, 0.9, 0.0)], ids=str
)
def test_two_lobe_normalisation(model: TwoLobeHG) -> None:
    th = grid_for(model)
    p = model.pdf(th)
    assert abs(sphere_integral(th, p) - 1.0) < NORM_TOL
    assert abs(TabulatedPhase(th, p).normalization_factor - 1.0) < NORM_TOL


@pytest.mark.parametrize("which", ["mie_mono", "mie_poly"])
def test_mie_normalisation(which: str, request: pytest.FixtureRequest) -> None:
    model: MiePhase = request.getfixturevalue(which)
    th = grid_for(model)
    p = model.pdf(th)
    assert abs(sphere_integral(th, p) - 1.0) < NORM_TOL
    assert abs(TabulatedPhase(th, p).normalization_factor - 1.0) < NORM_TOL
    # and by adaptive quadrature of the model itself
    total = 2 * math.pi * quad(lambda m: float(model.pdf_mu(m)), -1, 1, epsabs=0, epsrel=1e-12, limit=400)[0]
    assert abs(total - 1.0) < 1e-10


# ---------------------------------------------------------------------------- mean cosine


@pytest.mark.parametrize("g", HG_GS)
def test_hg_mean_cosine(g: float) -> None:
    m = HenyeyGreenstein(g)
    assert m.mean_cosine() == g
    # independent check: quadrature of μ p(μ) in the variable of the peak
    c = (1 - abs(g)) ** 2 / (2 * max(abs(g), 1e-3))
    pts = [float(1 - c * 10**k) for k in range(0, 8) if c * 10**k < 2] if g > 0 else None
    num = 2 * math.pi * quad(lambda u: u * float(m.pdf_mu(u)), -1, 1, points=pts, epsabs=1e-13, epsrel=1e-12, limit=400)[0]
    assert abs(num - g) < 1e-9, f"∫ μ p dω = {num!r}, g = {g}"
    table = m.to_table()
    assert abs(table.mean_cosine() - g) < 1e-6, f"table mean cosine {table.mean_cosine()!r} vs g = {g}"


def test_two_lobe_and_mie_mean_cosine(mie_mono: MiePhase) -> None:
    m = TwoLobeHG(0.7, 0.9, -0.4)
    assert m.mean_cosine() == pytest.approx(0.7 * 0.9 - 0.3 * 0.4, abs=1e-15)
    assert abs(m.to_table().mean_cosine() - m.mean_cosine()) < 1e-6
    _, _, _, g_mie = miepython.efficiencies_mx(mie_mono.m_rel, mie_mono.size_parameter)
    assert abs(mie_mono.mean_cosine() - float(g_mie)) < 1e-10
    assert abs(mie_mono.to_table().mean_cosine() - float(g_mie)) < 1e-6


# ---------------------------------------------------------------------------- Mie


def test_mie_matches_miepython(mie_mono: MiePhase) -> None:
    mu = np.linspace(-1, 1, 2001)
    ref = miepython.i_unpolarized(mie_mono.m_rel, mie_mono.size_parameter, mu, norm="one")
    rel = np.abs(mie_mono.pdf_mu(mu) / ref - 1).max()
    assert rel < 1e-9, f"Legendre expansion vs miepython: max rel error {rel:.2e} (tol 1e-9)"
    assert mie_mono.size_parameter == pytest.approx(math.pi * 1000 * 1.33 / 550.0, rel=1e-14)


def test_mie_polydisperse_is_weighted_mean(mie_poly: MiePhase) -> None:
    # broader distribution → washes out the ripples; p stays positive, normalised, g between the extremes
    th = np.linspace(0, math.pi, 721)
    p = mie_poly.pdf(th)
    assert np.all(p > 0)
    gs = [MiePhase(1.1, 540.0, d).mean_cosine() for d in (0.8 * math.exp(-0.6), 0.8 * math.exp(0.6))]
    assert min(gs) < mie_poly.mean_cosine() < max(gs)
    mono = MiePhase(1.1, 540.0, 0.8)
    assert abs(mono.mean_cosine() - mie_poly.mean_cosine()) > 1e-3  # the distribution does something


def test_mie_polydisperse_against_miepython_average() -> None:
    """Independent size average: miepython's own intensities (norm='qsca') on a 7× finer x grid."""
    model = MiePhase(1.2, 550.0, 1.0, sigma_ln=0.2)
    x0, sig = model.size_parameter, 0.2
    xs = np.linspace(x0 * math.exp(-6 * sig), x0 * math.exp(6 * sig), 1200)
    dens = np.exp(-0.5 * (np.log(xs / x0) / sig) ** 2) / xs
    mu = np.array([-0.9, -0.3, 0.2, 0.7, 0.95, 0.999, 1.0])
    num = np.zeros(mu.size)
    den = 0.0
    for x, n in zip(xs, dens, strict=True):
        num += n * x * x * miepython.i_unpolarized(model.m_rel, x, mu, norm="qsca")
        den += n * x * x * float(miepython.efficiencies_mx(model.m_rel, x)[1])
    rel = np.abs(model.pdf_mu(mu) / (num / den) - 1).max()
    assert rel < 1e-8, f"polydisperse Mie vs miepython size average: {rel:.2e} (tol 1e-8)"


def test_mie_size_average_converged() -> None:
    coarse = MiePhase(1.2, 550.0, 1.0, sigma_ln=0.3)
    fine = MiePhase(1.2, 550.0, 1.0, sigma_ln=0.3, x_step=0.05)
    th = np.linspace(0, math.pi, 361)
    rel = np.abs(coarse.pdf(th) / fine.pdf(th) - 1).max()
    assert rel < 1e-6, f"default x_step vs 3× finer: {rel:.2e}"


def test_mie_per_channel() -> None:
    rgb = mie_rgb(1.2, 1.0, sigma_ln=0.2)
    assert sorted(rgb) == ["B", "G", "R"]
    assert {ch: m.wavelength_nm for ch, m in rgb.items()} == CHANNEL_WAVELENGTHS_NM
    # shorter wavelength = larger size parameter = narrower forward peak
    assert rgb["B"].pdf(0.0) > rgb["G"].pdf(0.0) > rgb["R"].pdf(0.0)
    base = MiePhase(1.2, 550.0, 1.0, sigma_ln=0.2)
    assert base.for_channel("R") == rgb["R"]
    spec_model = parse_phase_spec("mie:d=1um,m=1.2,sigma=0.2", channel="B")
    assert isinstance(spec_model, MiePhase) and spec_model == rgb["B"]
    with pytest.raises(ValueError, match="wl"):
        parse_phase_spec("mie:d=1um,m=1.2")
    with pytest.raises(ValueError, match="channel"):
        base.for_channel("G1")


# ---------------------------------------------------------------------------- sampling


def _chi2_pvalue(model: PhaseModel, cap_mass, *, seed: int, n: int = 200_000, bins: int = 50) -> float:
    """Draw μ by linear interpolation of the model's sampling table; χ² against the exact CDF in μ."""
    table = model.sampling_table(4097)
    u_nodes = np.linspace(0.0, 1.0, table.size)
    rng = np.random.default_rng(seed)
    mu = np.interp(rng.random(n), u_nodes, table)
    # equal-probability bins in μ from the exact CDF (so every bin is well populated)
    edges = np.interp(np.linspace(0, 1, bins + 1), u_nodes, table)
    edges[0], edges[-1] = -1.0, 1.0
    probs = np.diff(1.0 - cap_mass(1.0 - edges))
    counts, _ = np.histogram(mu, bins=edges)
    return float(chisquare(counts, probs / probs.sum() * n).pvalue)


def _dynamic_table() -> TabulatedPhase:
    th = phase_grid(0.95, 2049)
    p = np.exp(-th / math.pi * math.log(1e6))  # spans exactly 1e6
    return TabulatedPhase(th, p)


SAMPLED: dict[str, PhaseModel] = {
    "hg0.9": HenyeyGreenstein(0.9),
    "hg0.999": HenyeyGreenstein(0.999),
    "hg-0.7": HenyeyGreenstein(-0.7),
    "2hg": TwoLobeHG(0.8, 0.95, -0.3),
    "table-1e6": _dynamic_table(),
    "table-hg0.999": HenyeyGreenstein(0.999).to_table(),
}


@pytest.mark.parametrize("key", sorted(SAMPLED))
def test_sampling_table_reproduces_pdf(key: str) -> None:
    model = SAMPLED[key]
    table = model.sampling_table(4097)
    assert table.dtype == np.float64 and table.shape == (4097,)
    assert table[0] == -1.0 and table[-1] == 1.0
    assert np.all(np.diff(table) >= 0), "sampling table must be monotonic"
    exact_cdf = HenyeyGreenstein(0.999).cap_mass if key == "table-hg0.999" else model.cap_mass  # type: ignore[attr-defined]
    pval = _chi2_pvalue(model, exact_cdf, seed=12345)
    assert pval > 1e-3, f"χ² p-value {pval:.2e} for {key} (N = 2e5, 50 bins, seed 12345; threshold 1e-3)"


def test_sampling_chi2_detects_wrong_table() -> None:
    wrong = HenyeyGreenstein(0.88)
    pval = _chi2_pvalue(wrong, HenyeyGreenstein(0.9).cap_mass, seed=12345)
    assert pval < 1e-6, f"a g = 0.88 table passed as g = 0.9 (p = {pval:.2e})"


def test_mie_sampling(mie_poly: MiePhase) -> None:
    pval = _chi2_pvalue(mie_poly, mie_poly.cap_mass, seed=7)
    assert pval > 1e-3


def test_sampling_table_is_exact_inverse() -> None:
    u = np.linspace(0, 1, 4097)
    for model in (HenyeyGreenstein(0.999), TwoLobeHG(0.6, 0.99, -0.5), _dynamic_table()):
        mu = model.sampling_table(4097)
        err = np.abs(1.0 - model.cap_mass(1.0 - mu) - u).max()
        assert err < 1e-9, f"{model!r}: |F(F⁻¹(u)) − u| = {err:.1e}"


# ---------------------------------------------------------------------------- tables


def test_table_interpolation_of_sharp_peak() -> None:
    m = HenyeyGreenstein(0.999)
    th = phase_grid(0.999)
    t = TabulatedPhase(th, 4 * math.pi * m.pdf(th))  # any scale: renormalised
    mid = 0.5 * (th[1:] + th[:-1])
    rel = np.abs(t.pdf(mid) / m.pdf(mid) - 1).max()
    assert rel < 1e-5, f"log-linear interpolation error {rel:.2e} at g = 0.999 (tol 1e-5)"
    assert t.normalization_factor == pytest.approx(4 * math.pi, rel=1e-6)
    np.testing.assert_allclose(t.pdf_mu(np.cos(th[::97])), t.values[::97], rtol=1e-9)


def test_table_partial_range_and_zeros() -> None:
    th = np.array([0.1, 0.5, 1.0, 2.0])
    v = np.array([2.0, 1.0, 0.0, 0.0])
    t = TabulatedPhase(th, v)
    assert t.pdf(0.0) == pytest.approx(t.pdf(0.1))  # held constant towards θ = 0
    assert t.pdf(3.0) == 0.0
    total = 2 * math.pi * quad(lambda m: float(t.pdf_mu(m)), -1, 1, points=list(np.cos(th)), epsabs=0,
                               epsrel=1e-12)[0]
    assert total == pytest.approx(1.0, abs=1e-10)
    s = t.sampling_table(1001)
    assert np.all(np.diff(s) >= 0) and s.min() >= -1 and s.max() <= 1
    assert s[1] >= math.cos(1.0) - 1e-12  # nothing sampled where p = 0


@pytest.mark.parametrize(
    ("theta", "values", "match"),
    [
        ([0.0], [1.0], "at least 2"),
        ([0.0, 1.0], [1.0], "values has 1"),
        ([0.0, float("nan")], [1.0, 1.0], r"theta\[1\]"),
        ([0.0, 1.0], [1.0, float("inf")], r"values\[1\]"),
        ([0.0, 4.0], [1.0, 1.0], "outside"),
        ([1.0, 0.5], [1.0, 1.0], "strictly increasing"),
        ([0.0, 1.0], [1.0, -1.0], "negative"),
        ([0.0, 1.0], [0.0, 0.0], "all zero"),
    ],
)
def test_table_validation(theta, values, match) -> None:
    with pytest.raises(ValueError, match=match):
        TabulatedPhase(theta, values)


# ---------------------------------------------------------------------------- specs


@pytest.mark.parametrize(
    "model",
    [
        HenyeyGreenstein(0.9),
        HenyeyGreenstein(-0.123456789),
        TwoLobeHG(0.8, 0.95, -0.3),
        MiePhase(1.2, 550.0, 1.0),
        MiePhase(complex(1.15, 0.001), 460.0, 2.5, n_medium=1.34, sigma_ln=0.25, n_sizes=16, x_step=0.2),
        TabulatedPhase([0.0, 0.5, math.pi], [3.0, 1.0, 0.5]),
    ],
    ids=lambda m: m.name,
)
def test_spec_round_trip(model) -> None:
    again = parse_phase_spec(model.spec())
    assert type(again) is type(model)
    assert again == model
    th = np.linspace(0, math.pi, 50)
    np.testing.assert_array_equal(again.pdf(th), model.pdf(th))


def test_table_files(tmp_path) -> None:
    from phasecat.schemas.phase import PhaseFunctionTable

    th = phase_grid(0.8, 513)
    p = HenyeyGreenstein(0.8).pdf(th)
    csv = tmp_path / "p.csv"
    csv.write_text("theta_rad,p\n# comment\n" + "\n".join(f"{float(a)!r},{float(b)!r}" for a, b in zip(th, p, strict=True)))
    js = tmp_path / "p.json"
    js.write_text(json.dumps({"theta": th.tolist(), "values": (4 * math.pi * p).tolist()}))
    rec = PhaseFunctionTable(channel="G", theta=th.tolist(), values=p.tolist(), g=0.8)
    rj = tmp_path / "rec.json"
    rj.write_text(rec.model_dump_json())
    multi = tmp_path / "rgb.json"
    multi.write_text(json.dumps({"R": {"theta": [0, 1, math.pi], "values": [1, 1, 1]},
                                 "G": {"theta": th.tolist(), "values": p.tolist()}}))
    direct = TabulatedPhase(th, p)
    for spec, kw in ((f"table:{csv}", {}), (f"table:{js}", {}), (f"table:{rj}", {}), (f"table:{multi}", {"channel": "G"}),
                     ("table:p.csv", {"base_dir": tmp_path})):
        t = parse_phase_spec(spec, **kw)
        assert isinstance(t, TabulatedPhase)
        np.testing.assert_allclose(t.pdf(th), direct.pdf(th), rtol=1e-12, err_msg=spec)
    assert parse_phase_spec(f"table:{csv}").spec() == f"table:{csv}"
    with pytest.raises(ValueError, match="channel"):
        parse_phase_spec(f"table:{multi}")
    with pytest.raises(ValueError, match="does not exist"):
        parse_phase_spec(f"table:{tmp_path / 'missing.csv'}")
    bad = tmp_path / "bad.csv"
    bad.write_text("0,1\n0.5,oops\n")
    with pytest.raises(ValueError, match="bad.csv:2"):
        parse_phase_spec(f"table:{bad}")


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("hg", "kind"),
        ("hg:", "hg spec"),
        ("hg:1.0", r"\|g\| < 1"),
        ("hg:-1.5", r"\|g\| < 1"),
        ("hg:nan", "finite"),
        ("hg:abc", "g = 'abc'"),
        ("2hg:0.5,0.9", "3 comma-separated"),
        ("2hg:-0.1,0.9,0.1", "weight"),
        ("2hg:0.5,0.9,1.2", "g2"),
        ("mie:d=1um,wl=550nm", "missing m"),
        ("mie:d=1parsec,m=1.2,wl=550nm", "unit 'parsec'"),
        ("mie:d=1um,m=1.2,wl=550nm,colour=red", "unknown key"),
        ("mie:d=1um,m=1.2,wl=-550nm", "wavelength_nm"),
        ("mie:d=1um,m=1.2,wl=550nm,sigma=-1", "sigma_ln"),
        ("mie:d=1um,m=x,wl=550nm", "m='x'"),
        ("mie:d1um", "KEY=VALUE"),
        ("table:", "missing FILE"),
        ("table:{not json", "inline JSON"),
        ("rayleigh:1", "unknown kind"),
    ],
)
def test_bad_specs(spec: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        parse_phase_spec(spec)


def test_model_validation() -> None:
    for bad in (1.0, -1.0, 1.5, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="g = "):
            HenyeyGreenstein(bad)
    with pytest.raises(ValueError, match="weight"):
        TwoLobeHG(-0.1, 0.5, 0.2)
    with pytest.raises(ValueError, match="weight"):
        TwoLobeHG(float("nan"), 0.5, 0.2)
    with pytest.raises(ValueError, match="g2"):
        TwoLobeHG(0.5, 0.5, 1.0)
    with pytest.raises(ValueError, match="theta"):
        HenyeyGreenstein(0.5).pdf([0.1, float("nan")])
    with pytest.raises(ValueError, match="outside"):
        HenyeyGreenstein(0.5).pdf_mu([1.5])
    with pytest.raises(ValueError, match="diameter_um"):
        MiePhase(1.2, 550, 0.0)
    with pytest.raises(ValueError, match="m_rel"):
        MiePhase(float("nan"), 550, 1.0)
    with pytest.raises(ValueError, match="n = "):
        HenyeyGreenstein(0.5).sampling_table(1)
    with pytest.raises(ValueError, match="g = "):
        phase_grid(1.0)


def test_models_are_immutable(mie_mono: MiePhase) -> None:
    table = HenyeyGreenstein(0.5).to_table(phase_grid(0.5, 65))
    for model, attr in ((HenyeyGreenstein(0.5), "g"), (TwoLobeHG(0.5, 0.9, 0.1), "weight"), (table, "source"),
                        (mie_mono, "diameter_um")):
        with pytest.raises(AttributeError):
            setattr(model, attr, 0.1)
    with pytest.raises(ValueError):
        table.values[0] = 1.0
    assert hash(table) == hash(HenyeyGreenstein(0.5).to_table(phase_grid(0.5, 65)))


def test_phase_grid_shape() -> None:
    th = phase_grid(0.999, 1025)
    assert th.shape == (1025,) and th[0] == 0.0 and th[-1] == math.pi
    assert np.all(np.diff(th) > 0)
    # refined at the forward peak: the first step is far below the uniform one
    assert th[1] < 0.05 * (math.pi / 1024)
    back = phase_grid(-0.999, 1025)
    assert (math.pi - back[-2]) < 0.05 * (math.pi / 1024)


# ---------------------------------------------------------------------------- fits


def test_fit_hg_recovers_g() -> None:
    th = phase_grid(0.85, 1025)
    p = HenyeyGreenstein(0.85).pdf(th)
    fit = fit_hg(th, 4 * math.pi * p, theta_range=(0.02, 1.2))
    assert fit.params["g"] == pytest.approx(0.85, abs=1e-8)
    assert fit.params["scale"] == pytest.approx(4 * math.pi, rel=1e-8)
    assert fit.residual_rms_log < 1e-8
    assert fit.theta_range == (0.02, 1.2)
    assert fit.n_points == int(np.count_nonzero((th >= 0.02) & (th <= 1.2)))
    rec = fit.to_record()
    assert rec.model == "hg" and rec.params["g"] == fit.params["g"]


def test_fit_hg_with_noise() -> None:
    rng = np.random.default_rng(2018)
    th = np.linspace(0.01, 1.0, 300)
    p = HenyeyGreenstein(0.93).pdf(th) * np.exp(rng.normal(0, 0.03, th.size))
    fit = fit_hg(th, p, weights=np.full(th.size, 1 / 0.03**2))
    assert fit.params["g"] == pytest.approx(0.93, abs=2e-3)
    assert 0.02 < fit.residual_rms_log < 0.04, "rms of the ln residual should match the 3 % noise"


def test_fit_two_lobe_recovers_parameters() -> None:
    truth = TwoLobeHG(0.8, 0.95, -0.3)
    th = grid_for(truth, 801)
    fit = fit_two_lobe_hg(th, truth.pdf(th))
    for k, v in (("weight", 0.8), ("g1", 0.95), ("g2", -0.3)):
        assert fit.params[k] == pytest.approx(v, abs=1e-5), f"{k}: {fit.params[k]!r} vs {v}"
    assert fit.model.name == "2hg"


def test_fit_best_chooses_by_bic() -> None:
    rng = np.random.default_rng(5)
    th = np.linspace(0.02, math.pi, 400)
    noise = np.exp(rng.normal(0, 0.02, th.size))
    hg = fit_best(th, HenyeyGreenstein(0.7).pdf(th) * noise)
    assert hg.model.name == "hg", f"HG data fitted as {hg.model.name} (BIC)"
    two = fit_best(th, TwoLobeHG(0.85, 0.9, -0.4).pdf(th) * noise)
    assert two.model.name == "2hg"
    assert two.bic < fit_hg(th, TwoLobeHG(0.85, 0.9, -0.4).pdf(th) * noise).bic


def test_fit_validation() -> None:
    th = np.linspace(0, 1, 20)
    with pytest.raises(ValueError, match="values has"):
        fit_hg(th, np.ones(19))
    with pytest.raises(ValueError, match="at least 5"):
        fit_hg(th, np.ones(20), theta_range=(0.0, 0.1))
    with pytest.raises(ValueError, match=r"values\[3\]"):
        fit_hg(th, np.where(np.arange(20) == 3, np.nan, 1.0))
    with pytest.raises(ValueError, match="weights"):
        fit_hg(th, np.ones(20), weights=-np.ones(20))
    with pytest.raises(ValueError, match="criterion"):
        fit_best(th, np.ones(20), criterion="mdl")
