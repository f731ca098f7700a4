"""Previews of the liquid itself: concentration from the dilution, denoising, Mitsuba variant, progress.

Images are tiny (≤ 32×32, few samples), seeds fixed; statistical checks state their tolerance.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from phasecat.pipelines.phase import HenyeyGreenstein
from phasecat.pipelines.render import (
    concentration_from_conditions,
    denoise_image,
    denoiser_available,
    find_libllvm,
    guide_buffers,
    parse_dilution,
    render_backdrop,
    render_preview,
)
from tests.conftest import require

HG9 = HenyeyGreenstein(0.9)


def grey(phase, sigma_t, sigma_s):
    return {c: (phase, sigma_t, sigma_s) for c in ("R", "G", "B")}


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a, dtype=np.float64))))


# ---------------------------------------------------------------- concentration


@pytest.mark.parametrize(
    ("value", "factor"),
    [(400, 400.0), ("1:400", 400.0), ("1/20", 20.0), (" 2 : 50 ", 25.0), (1, 1.0), ("12.5", 12.5)],
)
def test_dilution_factor_parsed(value, factor):
    assert parse_dilution(value) == pytest.approx(factor)


@pytest.mark.parametrize("value", [0.5, "400:1", "1:0", "one to ten", float("nan"), True, None])
def test_impossible_dilution_refused(value):
    with pytest.raises(ValueError, match="dilution"):
        parse_dilution(value)


def test_concentration_from_conditions():
    class Conditions:
        dilution = "1:400"

    assert concentration_from_conditions({"dilution": 20}) == 20.0
    assert concentration_from_conditions(Conditions()) == 400.0
    assert concentration_from_conditions({"volume_fraction": 0.05}) == pytest.approx(20.0)
    assert concentration_from_conditions({"temperature_c": 21}) is None
    assert concentration_from_conditions(None) is None
    with pytest.raises(ValueError, match=r"conditions\.volume_fraction"):
        concentration_from_conditions({"volume_fraction": 2.0})
    with pytest.raises(ValueError, match=r"conditions\.dilution"):
        concentration_from_conditions({"dilution": "0.1"})


def test_concentration_scales_the_coefficients_of_the_diluted_sample():
    """σ of a 1:4 sample rendered at concentration 4 is the undiluted liquid: the same image, bit for bit."""
    kw = {"scene": "sphere", "width": 12, "height": 12, "samples": 4, "seed": 3, "denoise": False}
    liquid = render_preview(grey(HG9, 0.2, 0.18), **kw)
    diluted = render_preview(grey(HG9, 0.05, 0.045), concentration=4.0, **kw)
    from_conditions = render_preview(grey(HG9, 0.05, 0.045), conditions={"dilution": "1:4"}, **kw)
    assert np.array_equal(liquid.image, diluted.image) and np.array_equal(liquid.image, from_conditions.image)
    assert diluted.concentration == 4.0 and diluted.groups[0].sigma_t["R"] == pytest.approx(0.2)
    assert any("1:4" in n for n in from_conditions.notes), from_conditions.notes
    # an explicit concentration wins over the conditions
    explicit = render_preview(grey(HG9, 0.05, 0.045), concentration=1.0, conditions={"dilution": 4}, **kw)
    assert explicit.concentration == 1.0
    with pytest.raises(ValueError, match="concentration"):
        render_preview(grey(HG9, 0.05, 0.045), concentration=0.0, **kw)


def test_undiluted_absorber_follows_beer_lambert():
    """A sample diluted 1:8 with σt = ln 2 / (8 · 48 mm) transmits 1/2 through the 48 mm ball undiluted."""
    sigma_t = math.log(2.0) / 48.0
    kw = {"width": 32, "height": 32, "samples": 256, "seed": 5}
    img = render_preview(grey(HG9, sigma_t / 8, 0.0), scene="sphere", ior=1.0, concentration=8, denoise=False, **kw)
    back = render_backdrop("sphere", **kw)
    c = (slice(15, 17), slice(15, 17))
    # 1024 Bernoulli(0.5) samples per channel: SE 1.6 %; tolerance 8 %
    assert float(img.image[c].sum() / back[c].sum()) == pytest.approx(0.5, rel=0.08)


# ---------------------------------------------------------------- denoising


def test_guide_buffers_fill_delta_surfaces_and_validate():
    aov = np.zeros((2, 2, 6))
    aov[0, 0, :3] = (0.45, 0.45, 0.45)
    aov[0, 0, 3:] = (0.0, 1.0, 0.0)
    aov[1, 1, :3] = (2.0, np.nan, 0.2)
    albedo, normal = guide_buffers(aov)
    assert albedo.dtype == np.float32 and albedo.shape == (2, 2, 3)
    assert albedo[0, 0].tolist() == pytest.approx([0.45] * 3) and albedo[0, 1].tolist() == [1.0, 1.0, 1.0]
    assert albedo[1, 1].tolist() == pytest.approx([1.0, 0.0, 0.2])  # clipped to [0, 1], NaN → 0
    assert normal[0, 0].tolist() == [0.0, 1.0, 0.0] and normal[0, 1].tolist() == [0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="HxWx6"):
        guide_buffers(np.zeros((2, 2, 3)))


def test_denoise_image_refuses_bad_input():
    require(denoiser_available(), "pyoidn (Intel Open Image Denoise) is not installed")
    img = np.full((8, 8, 3), 0.5, dtype=np.float32)
    with pytest.raises(ValueError, match="finite"):
        denoise_image(np.where(img > 0, np.nan, img))
    with pytest.raises(ValueError, match="albedo"):
        denoise_image(img, normal=np.zeros_like(img))
    with pytest.raises(ValueError, match="shape"):
        denoise_image(img, albedo=np.ones((4, 4, 3)))
    # a flat image stays flat (within 5 %: the filter's network is not exact on featureless input)
    flat = denoise_image(np.full((64, 64, 3), 0.5, dtype=np.float32))
    assert flat.dtype == np.float32 and np.allclose(flat, 0.5, rtol=0.05), (flat.min(), flat.max())


@pytest.mark.slow
def test_denoised_preview_is_closer_to_the_converged_image():
    """Both images kept; the denoised 4-spp preview is nearer a 128-spp reference than the noisy one.

    64² is about the smallest image the filter's network works on (at 32² it blurred the sphere's rim
    into a larger error than the noise it removed)."""
    require(denoiser_available(), "pyoidn (Intel Open Image Denoise) is not installed")
    media = {"R": (HG9, 0.06, 0.055), "G": (HG9, 0.08, 0.06), "B": (HG9, 0.12, 0.06)}
    kw = {"scene": "sphere", "width": 64, "height": 64}
    out = render_preview(media, samples=4, seed=1, denoise=True, **kw)
    ref = render_preview(media, samples=128, seed=2, denoise=False, **kw)
    assert out.denoised is not None and out.denoised.shape == out.image.shape
    assert np.all(np.isfinite(out.denoised)) and out.denoised.min() >= 0
    assert out.png != out.png_noisy and out.denoise_seconds is not None
    assert any("Open Image Denoise" in n for n in out.notes), out.notes
    err_noisy = rms(out.image - ref.image)
    err_denoised = rms(out.denoised - ref.image)
    # the reference's own noise (≈ 1/6 of the preview's) and the filter's blur at this small size set a
    # floor (measured: 0.63 of the noisy error); without a gain of a quarter the filter is not working
    assert err_denoised < 0.75 * err_noisy, (err_denoised, err_noisy)
    # the denoiser moves no light: the image mean agrees within 3 % (noise of the 4-spp mean ≈ 0.5 %)
    assert float(out.denoised.mean()) == pytest.approx(float(ref.image.mean()), rel=0.03)


def test_denoise_off_keeps_one_image():
    out = render_preview(grey(HG9, 0.05, 0.04), width=8, height=8, samples=2, denoise=False)
    assert out.denoised is None and out.png == out.png_noisy and out.denoise_seconds is None
    assert out.preview is out.image


# ---------------------------------------------------------------- variant


def test_libllvm_search_skips_the_versions_that_crash(tmp_path, monkeypatch):
    from phasecat.pipelines.render import variant as render

    for name in ("libLLVM-14.so.1", "libLLVM-15.so", "libLLVM.so"):
        (tmp_path / name).write_bytes(b"")
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    monkeypatch.setattr(render, "_LIB_DIRS", (str(tmp_path),))
    assert find_libllvm() is None
    (tmp_path / "libLLVM.so.19.1").write_bytes(b"")
    (tmp_path / "libLLVM-17.so").write_bytes(b"")
    assert find_libllvm() == str(tmp_path / "libLLVM.so.19.1")
    # an explicit path is taken as given, or refused when it is not a file
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(tmp_path / "libLLVM-17.so"))
    assert find_libllvm() == str(tmp_path / "libLLVM-17.so")
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(tmp_path / "missing.so"))
    assert find_libllvm() is None


@pytest.mark.slow
def test_scalar_and_llvm_variants_render_the_same_liquid(monkeypatch):
    """The LLVM variant is a faster route to the same image: means agree within 4 standard errors."""
    require(find_libllvm() is not None, "no libLLVM ≥ 16 (Debian: apt-get install libllvm19)")
    media = {"R": (HG9, 0.05, 0.045), "G": (HenyeyGreenstein(0.5), 0.08, 0.05), "B": (HG9, 0.12, 0.03)}
    kw = {"scene": "sphere", "width": 16, "height": 16, "samples": 64, "seed": 4, "denoise": False}
    outs = {}
    for variant in ("scalar_rgb", "llvm_ad_rgb"):
        monkeypatch.setenv("PHASECAT_MITSUBA_VARIANT", variant)
        outs[variant] = render_preview(media, **kw)
        assert outs[variant].variant == variant and variant in outs[variant].renderer
    monkeypatch.delenv("PHASECAT_MITSUBA_VARIANT")
    a, b = outs["scalar_rgb"], outs["llvm_ad_rgb"]
    for c in range(3):
        ma, mb = float(a.image[..., c].mean()), float(b.image[..., c].mean())
        # SE of a channel mean from the pixel noise (pixels independent: box filter)
        se = math.hypot(a.pixel_rel_noise * ma, b.pixel_rel_noise * mb) / math.sqrt(a.image[..., c].size)
        assert abs(ma - mb) < 4 * se, (c, ma, mb, se)


# ---------------------------------------------------------------- progress


def test_progress_reports_every_pass_and_the_denoiser():
    calls: list[tuple[str, int, int]] = []
    render_preview(grey(HG9, 0.05, 0.04), width=8, height=8, samples=16, seed=1,
                   progress=lambda stage, done, total: calls.append((stage, done, total)))
    renders = [c for c in calls if c[0] == "render"]
    assert [d for _, d, _ in renders] == [2, 4, 6, 8, 10, 12, 14, 16]
    assert all(t == 16 for _, _, t in renders)
    if denoiser_available():
        assert calls[-2:] == [("denoise", 0, 1), ("denoise", 1, 1)]
    adaptive: list[tuple[str, int, int]] = []
    out = render_preview(grey(HG9, 0.04, 0.036), scene="sphere", width=12, height=12, samples=8, seed=2,
                         target_rel_noise=0.15, denoise=False, progress=lambda *a: adaptive.append(a))
    done = [d for _, d, _ in adaptive]
    assert done == sorted(done) and done[-1] == out.samples
    assert all(d <= t for _, d, t in adaptive)
