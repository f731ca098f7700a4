"""Preview renderer (pipelines.render): tabulation, scenes, channel grouping, noise, invalid input.

Images are tiny (≤ 32×32, few samples) and seeds fixed; statistical checks state their tolerance.
"""

from __future__ import annotations

import io
import math

import numpy as np
import pytest

from phasecat.pipelines.phase import HenyeyGreenstein, TabulatedPhase, TwoLobeHG, phase_grid
from phasecat.pipelines.render import (
    TAB_N_MAX,
    render_backdrop,
    render_preview,
    tabulate_phase,
    tonemap_srgb,
)
from phasecat.schemas import Channel, PhaseFunctionTable

HG0 = HenyeyGreenstein(0.0)
HG9 = HenyeyGreenstein(0.9)


def grey(phase, sigma_t, sigma_s):
    return {c: (phase, sigma_t, sigma_s) for c in ("R", "G", "B")}


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a, dtype=np.float64))))


# ---------------------------------------------------------------- tabulation


def test_tabphase_orientation_matches_mitsuba_hg():
    """Our μ grid (−1 first, +1 last) evaluated by Mitsuba's tabphase equals Mitsuba's own hg."""
    from phasecat.pipelines.render import _mi, _tabphase_string

    mi = _mi()
    tab = tabulate_phase(HenyeyGreenstein(0.8))
    tp = mi.load_dict({"type": "tabphase", "values": _tabphase_string(tab.values)})
    hg = mi.load_dict({"type": "hg", "g": 0.8})
    ctx = mi.PhaseFunctionContext()
    mei = mi.MediumInteraction3f()
    mei.wi = mi.Vector3f(0.0, 0.0, 1.0)  # Mitsuba: towards the previous vertex
    mei.sh_frame = mi.Frame3f(mei.wi)
    for wo in ((0.0, 0.0, -1.0), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.6, 0.0, -0.8)):
        # scalar variants return a float, vectorised ones a one-lane array
        a = float(np.asarray(tp.eval_pdf(ctx, mei, mi.Vector3f(*wo))[1]).reshape(-1)[0])
        b = float(np.asarray(hg.eval_pdf(ctx, mei, mi.Vector3f(*wo))[1]).reshape(-1)[0])
        assert a == pytest.approx(b, rel=2e-3), f"tabphase {a} vs hg {b} at wo = {wo}"


def test_tabulation_refines_until_transport_is_kept():
    t5 = tabulate_phase(HenyeyGreenstein(0.5))
    t95 = tabulate_phase(HenyeyGreenstein(0.95))
    assert t5.n == 1025 and t95.n > t5.n, (t5.n, t95.n)
    for t in (t5, t95):
        assert t.truncated_fraction == 0.0
        assert t.transport_error <= 1e-3, t.transport_error
        assert abs(t.g_table - t.g_model) <= 1e-3 * (1 - t.g_model)


def test_unresolvable_peak_is_truncated_keeping_transport():
    t = tabulate_phase(HenyeyGreenstein(0.999))
    assert t.n == TAB_N_MAX
    assert 0.0 < t.truncated_fraction < 1.0
    # σs(1 − g) through the table within 2 % (the peak is 500× narrower than a grid cell)
    assert t.transport_error < 2e-2, t.transport_error
    assert np.all(np.isfinite(t.values)) and t.values.min() >= 0


def test_catalogue_table_with_extrapolated_tail_is_used_as_stored():
    theta = phase_grid(0.85, 513)
    hg = HenyeyGreenstein(0.85)
    measured = [bool(0.05 < t < 1.0) for t in theta]
    rec = PhaseFunctionTable(
        channel=Channel.R, theta=theta.tolist(), values=hg.pdf(theta).tolist(), measured=measured, g=0.85
    )
    t = tabulate_phase(rec)
    assert t.g_model == pytest.approx(0.85, abs=2e-3)
    assert t.transport_error <= 1e-3


# ---------------------------------------------------------------- invalid input


@pytest.mark.parametrize(
    ("media", "match"),
    [
        (grey(HG9, 0.1, 0.2), "sigma_s"),
        (grey(HG9, float("nan"), 0.0), "sigma_t"),
        (grey(HG9, -1.0, 0.0), "sigma_t"),
        ({"R": (HG9, 0.1, 0.05), "G": (HG9, 0.1, 0.05)}, "missing"),
        ({**grey(HG9, 0.1, 0.05), "X": (HG9, 0.1, 0.05)}, "channel"),
        (grey(3j, 0.1, 0.05), "phase"),
        (grey("hg:1.5", 0.1, 0.05), "phase"),
        ({c: (HG9, 0.1) for c in "RGB"}, "phase, sigma_t, sigma_s"),
    ],
)
def test_invalid_media_refused(media, match):
    with pytest.raises(ValueError, match=match):
        render_preview(media, width=8, height=8, samples=1)


def test_nan_table_refused_naming_the_index():
    theta = np.linspace(0, math.pi, 50)
    values = np.full(50, 1 / (4 * math.pi))
    values[7] = np.nan
    with pytest.raises(ValueError, match=r"values\[7\]"):
        render_preview(grey({"theta": theta, "values": values}, 0.1, 0.05), width=8, height=8, samples=1)
    # a record that bypassed validation is still caught
    rec = PhaseFunctionTable.model_construct(channel=Channel.G, theta=theta.tolist(), values=values.tolist(), g=0.0)
    with pytest.raises(ValueError, match="not finite"):
        render_preview(grey(rec, 0.1, 0.05), width=8, height=8, samples=1)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"scene": "cathedral"}, "scene"),
        ({"samples": 0}, "samples"),
        ({"width": 2.5}, "width"),
        ({"target_rel_noise": -0.1}, "target_rel_noise"),
        ({"noise_metric": "max"}, "noise_metric"),
        ({"ior": 0.0}, "ior"),
    ],
)
def test_invalid_options_refused(kwargs, match):
    opts = {"width": 8, "height": 8, "samples": 1, **kwargs}
    with pytest.raises(ValueError, match=match):
        render_preview(grey(HG9, 0.1, 0.05), **opts)


# ---------------------------------------------------------------- images


def test_forward_peaked_and_isotropic_differ_beyond_noise():
    kw = {"scene": "sphere", "width": 32, "height": 32, "samples": 32, "seed": 1}
    iso = render_preview(grey(HG0, 0.3, 0.29), **kw)
    fwd = render_preview(grey(HG9, 0.3, 0.29), **kw)
    block = (slice(8, 24), slice(8, 24))  # inside the ball
    n = 16 * 16 * 3

    def se(out):  # standard error of the block mean from the renderer's pixel noise estimate
        return out.pixel_rel_noise * float(out.image.mean()) / math.sqrt(n)

    signal = abs(float(iso.image[block].mean() - fwd.image[block].mean()))
    noise = math.hypot(se(iso), se(fwd))
    assert signal > 5.0 * noise, f"g 0 vs g 0.9 differ by {signal:.4g} in the ball, standard error {noise:.4g}"


def test_clear_index_matched_medium_shows_the_backdrop():
    kw = {"width": 24, "height": 24, "samples": 16}
    clear = render_preview(grey(HG9, 0.0, 0.0), scene="tank", ior=1.0, seed=3, **kw).image
    back_a = render_backdrop("tank", seed=3, **kw)
    back_b = render_backdrop("tank", seed=4, **kw)
    noise = rms(back_a - back_b)
    diff = rms(clear - back_a)
    assert diff < 1.5 * noise + 1e-6, f"clear medium differs from the backdrop by {diff:.4g} (noise {noise:.4g})"
    # and the medium is really there: a black absorber hides the light box behind it
    dark = render_preview(grey(HG9, 1.0, 0.0), scene="tank", ior=1.0, seed=3, **kw).image
    assert dark.mean() < 0.8 * clear.mean(), (dark.mean(), clear.mean())


def test_absorption_follows_beer_lambert_in_mm():
    """Index-matched sphere of radius 24 mm, σs = 0: the centre pixels transmit exp(−σt · 48 mm)."""
    sigma_t = math.log(2.0) / 48.0
    kw = {"width": 32, "height": 32, "samples": 256}
    img = render_preview(grey(HG9, sigma_t, 0.0), scene="sphere", ior=1.0, seed=5, **kw).image
    back = render_backdrop("sphere", seed=5, **kw)
    c = (slice(15, 17), slice(15, 17))
    ratio = float(img[c].sum() / back[c].sum())
    # 1024 Bernoulli(0.5) samples per channel: SE 1.6 %; tolerance 8 %
    assert ratio == pytest.approx(0.5, rel=0.08), ratio


def test_identical_channels_rendered_once_and_grey():
    out = render_preview(grey(HG9, 0.05, 0.04), scene="tank", width=16, height=16, samples=4, seed=1)
    assert [g.channels for g in out.groups] == [("R", "G", "B")]
    assert any("rendered once" in n for n in out.notes), out.notes
    assert np.array_equal(out.image[..., 0], out.image[..., 1]) and np.array_equal(out.image[..., 1], out.image[..., 2])


def test_distinct_channels_rendered_separately_identical_ones_once():
    two = TwoLobeHG(0.7, 0.9, -0.4)
    media = {"R": (HG0, 0.05, 0.04), "G": (HG9, 0.05, 0.04), "B": (two, 0.05, 0.04)}
    out = render_preview(media, width=12, height=12, samples=2)
    assert sorted(g.channels for g in out.groups) == [("B",), ("G",), ("R",)]
    # same phase, different σ: still separate (grey renders are the efficient way)
    media = {"R": (HG9, 0.05, 0.04), "G": (HG9, 0.06, 0.04), "B": (HG9, 0.05, 0.04)}
    out = render_preview(media, width=12, height=12, samples=2)
    assert sorted(g.channels for g in out.groups) == [("G",), ("R", "B")]
    # absorbers with the same σt: their phase functions never enter, so one render
    media = {"R": (HG0, 0.05, 0.0), "G": (HG9, 0.05, 0.04), "B": (two, 0.05, 0.0)}
    out = render_preview(media, width=12, height=12, samples=2)
    assert sorted(g.channels for g in out.groups) == [("G",), ("R", "B")]
    assert any("no scattering" in n for n in out.notes), out.notes


def test_phase_grouping_renders_chromatic_coefficients_together():
    media = {"R": (HG9, 0.05, 0.04), "G": (HG9, 0.08, 0.07), "B": (HG0, 0.05, 0.0)}
    out = render_preview(media, width=12, height=12, samples=2, channel_grouping="phase")
    assert [g.channels for g in out.groups] == [("R", "G", "B")]
    assert out.groups[0].sigma_t == {"R": 0.05, "G": 0.08, "B": 0.05}
    assert any("does not scatter" in n for n in out.notes), out.notes
    with pytest.raises(ValueError, match="channel_grouping"):
        render_preview(media, width=8, height=8, samples=1, channel_grouping="colour")


def test_channel_keys_may_be_enums_and_tables():
    tab = HG9.to_table(phase_grid(0.9, 1025))
    assert isinstance(tab, TabulatedPhase)
    media = {Channel.R: (tab, 0.05, 0.04), Channel.G: (tab, 0.05, 0.04), Channel.B: (tab, 0.07, 0.04)}
    out = render_preview(media, width=12, height=12, samples=2)
    assert [g.channels for g in out.groups] == [("R", "G"), ("B",)]
    assert out.groups[1].sigma_t == {"B": 0.07}


def test_noise_falls_as_inverse_sqrt_samples_and_estimate_is_honest():
    kw = {"scene": "sphere", "width": 24, "height": 24}
    media = grey(HG9, 0.04, 0.036)
    lo = render_preview(media, samples=16, seed=11, **kw)
    hi = render_preview(media, samples=256, seed=11, **kw)
    ratio = lo.pixel_rel_noise / hi.pixel_rel_noise
    # ideal 4; generous band for the scatter of an 8-pass variance estimate
    assert 2.8 < ratio < 5.6, ratio
    # the estimate matches the real seed-to-seed scatter: rms(a − b) / √2 = rms pixel SE
    other = render_preview(media, samples=16, seed=12, **kw)
    empirical = rms(lo.image - other.image) / math.sqrt(2.0) / float(lo.image.mean())
    assert empirical == pytest.approx(lo.pixel_rel_noise, rel=0.35), (empirical, lo.pixel_rel_noise)


def test_adaptive_samples_stop_at_the_target():
    media = grey(HG9, 0.04, 0.036)
    out = render_preview(media, scene="sphere", width=16, height=16, samples=8, seed=2, target_rel_noise=0.1)
    assert out.converged is True
    assert out.rel_noise <= 0.1 and out.samples > 8, (out.rel_noise, out.samples)
    assert [s for s, _ in out.history] == sorted(s for s, _ in out.history)
    capped = render_preview(
        media, scene="sphere", width=16, height=16, samples=8, seed=2, target_rel_noise=1e-4, max_samples=16
    )
    assert capped.converged is False and capped.samples == 16
    assert any("max_samples" in n for n in capped.notes), capped.notes
    mean = render_preview(
        media, scene="sphere", width=16, height=16, samples=8, seed=2, target_rel_noise=0.01, noise_metric="mean"
    )
    assert mean.converged and mean.rel_noise == mean.mean_rel_noise <= 0.01


def test_time_budget_ends_a_render_early_with_a_note():
    media = grey(HG9, 0.04, 0.036)
    out = render_preview(media, width=16, height=16, samples=64, time_budget_s=1e-9)
    assert out.passes == 1 and out.samples == 8, (out.passes, out.samples)
    assert any("time budget" in n for n in out.notes), out.notes
    with pytest.raises(ValueError, match="time_budget_s"):
        render_preview(media, width=8, height=8, samples=1, time_budget_s=0)


def test_very_dense_medium_warns_about_truncated_paths():
    out = render_preview(grey(HG9, 5.0, 4.99), width=8, height=8, samples=1, max_depth=64)
    assert any("max_depth" in n and "darken" in n for n in out.notes), out.notes
    quiet = render_preview(grey(HG9, 0.05, 0.04), width=8, height=8, samples=1)
    assert not any("max_depth" in n for n in quiet.notes), quiet.notes


def test_png_is_deterministic_srgb():
    from PIL import Image

    media = grey(HG9, 0.05, 0.045)
    a = render_preview(media, width=16, height=12, samples=4, seed=9)
    b = render_preview(media, width=16, height=12, samples=4, seed=9)
    assert a.png == b.png and np.array_equal(a.image, b.image)
    im = Image.open(io.BytesIO(a.png_noisy))
    assert im.size == (16, 12) and im.mode == "RGB"
    assert "mitsuba" in im.info["Software"]
    assert np.array_equal(np.asarray(im), tonemap_srgb(a.image))
    # the preview PNG is the denoised image when there is one (pyoidn installed)
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(a.png))), tonemap_srgb(a.preview))
    assert a.image.dtype == np.float32 and a.image.shape == (12, 16, 3)
    assert tonemap_srgb(np.array([[[0.0, 0.5, 2.0]]])).tolist() == [[[0, 188, 255]]]


def test_glass_scene_holds_the_liquid():
    kw = {"width": 24, "height": 24, "samples": 8, "seed": 1}
    empty = render_backdrop("glass", **kw)
    wine = render_preview(
        {"R": (HG0, 0.01, 0.001), "G": (HG0, 0.2, 0.001), "B": (HG0, 0.15, 0.001)}, scene="glass", **kw
    )
    assert np.all(np.isfinite(wine.image))
    # the liquid absorbs green and blue much more than red
    r, g = wine.image[..., 0].sum() / empty[..., 0].sum(), wine.image[..., 1].sum() / empty[..., 1].sum()
    assert g < r - 0.03, (r, g)


def test_unresolvable_peak_renders_with_a_note():
    out = render_preview(grey(HenyeyGreenstein(0.999), 0.05, 0.04), width=8, height=8, samples=2)
    assert out.groups[0].truncated_fraction > 0
    assert out.groups[0].sigma_s["R"] < 0.04 and any("unscattered" in n for n in out.notes), out.notes


# ---------------------------------------------------------------- phasecat render


def _png_size(path):
    from PIL import Image

    with Image.open(path) as im:  # closed at once: an open file left to the collector is a warning
        return im.size


def test_cli_renders_a_model_and_an_extraction(tmp_path, capsys):
    import json

    from phasecat.schemas import ChannelCoefficients, ChannelDiagnostics, ExtractionResult
    from phasecat.services.cli import main

    out = tmp_path / "model.png"
    rc = main(["render", "--phase", "hg:0.9", "--sigma-t", "0.05,0.06,0.08", "--sigma-s", "0.04",
               "--size", "16x16", "--samples", "2", "--scene", "sphere", "--out", str(out),
               "--linear", str(tmp_path / "lin.npy"), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert _png_size(out) == (16, 16) and summary["samples"] == 2
    assert np.load(tmp_path / "lin.npy").shape == (16, 16, 3)
    assert [g["channels"] for g in summary["groups"]] == [["R"], ["G"], ["B"]]

    theta = phase_grid(0.85, 257)
    table = PhaseFunctionTable(channel=Channel.G, theta=theta.tolist(), values=HenyeyGreenstein(0.85).pdf(theta).tolist(), g=0.85)
    diag = ChannelDiagnostics(channel=Channel.G, theta_min=0.05, theta_max=0.7, n_measured=100,
                              coefficients_estimated=ChannelCoefficients(sigma_t=0.05, sigma_s=0.045))
    res = ExtractionResult(method="inverse", channels=[table], diagnostics=[diag], algorithm_version="test")
    path = tmp_path / "result.json"
    path.write_text(res.model_dump_json())
    # only G was extracted and only G's coefficients are known: σ must be given
    assert main(["render", "--extraction", str(path), "--size", "16x16", "--samples", "1", "--out", str(out)]) == 2
    assert "--sigma-t" in capsys.readouterr().err
    rc = main(["render", "--extraction", str(path), "--sigma-t", "0.05", "--sigma-s", "0.045",
               "--size", "16x16", "--samples", "2", "--out", str(out), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert [g["channels"] for g in summary["groups"]] == [["R", "G", "B"]]
    assert any("channel R is not in result.json" in n for n in summary["notes"]), summary["notes"]
    assert main(["render", "--phase", "hg:0.9", "--sigma-t", "0.1", "--sigma-s", "0.2", "--size", "16x16",
                 "--out", str(out)]) == 2
    assert "sigma_s" in capsys.readouterr().err


def test_cli_prints_one_line_keeps_the_noisy_image_and_shows_progress(tmp_path, capsys):

    from phasecat.pipelines.render import denoiser_available
    from phasecat.services.cli import main

    out = tmp_path / "milk.png"
    rc = main(["render", "--phase", "hg:0.9", "--sigma-t", "0.0005", "--sigma-s", "0.0004", "--concentration", "100",
               "--size", "16x16", "--samples", "4", "--scene", "sphere", "--out", str(out)])
    assert rc == 0
    cap = capsys.readouterr()
    lines = cap.out.strip().splitlines()
    assert len(lines) == 1, cap.out
    line = lines[0]
    assert "16×16" in line and "4 spp" in line and "×100 concentration" in line and str(out) in line, line
    assert "_rgb" in line, line  # the variant
    assert "render" in cap.err and "spp" in cap.err, cap.err  # the tqdm bar
    noisy = tmp_path / "milk.noisy.png"
    if denoiser_available():
        assert "denoised in" in line and noisy.exists() and _png_size(noisy) == (16, 16)
    # --no-denoise: one image, said so
    rc = main(["render", "--phase", "hg:0.9", "--sigma-t", "0.05", "--sigma-s", "0.04", "--no-denoise",
               "--no-progress", "--size", "16x16", "--samples", "2", "--out", str(tmp_path / "raw.png")])
    cap = capsys.readouterr()
    assert rc == 0 and "not denoised" in cap.out and not (tmp_path / "raw.noisy.png").exists()
    assert cap.err == "" or "note:" in cap.err, cap.err
    assert main(["render", "--phase", "hg:0.9", "--sigma-t", "0.05", "--sigma-s", "0.04", "--concentration", "-2",
                 "--size", "16x16", "--out", str(out)]) == 2
    assert "concentration" in capsys.readouterr().err


def test_variant_from_the_environment_is_checked(monkeypatch):
    from phasecat.pipelines.render import _mi, find_libllvm, mitsuba_variant

    monkeypatch.setenv("PHASECAT_MITSUBA_VARIANT", "scalar_spectral")
    with pytest.raises(ValueError, match="RGB variant"):
        _mi()
    monkeypatch.setenv("PHASECAT_MITSUBA_VARIANT", "warp_rgb")
    with pytest.raises(ValueError, match="not one of Mitsuba's variants"):
        _mi()
    monkeypatch.setenv("PHASECAT_MITSUBA_VARIANT", "scalar_rgb")
    assert mitsuba_variant() == "scalar_rgb" and _mi().variant() == "scalar_rgb"
    # unset: LLVM where a usable libLLVM is installed, scalar otherwise
    monkeypatch.delenv("PHASECAT_MITSUBA_VARIANT")
    expected = "llvm_ad_rgb" if find_libllvm() is not None else "scalar_rgb"
    assert mitsuba_variant() == expected
    assert _mi().variant() == expected
