"""The path depth from the energy budget: it grows with the optical thickness and the albedo, and a
render cut at the budget's depth keeps all but the tolerated share of the light."""

from __future__ import annotations

import pytest

from phasecat.pipelines.phase import HenyeyGreenstein
from phasecat.pipelines.render import depth_budget, render_preview
from phasecat.pipelines.render.depth import SURFACE_EVENTS


def test_the_budget_grows_with_thickness_and_albedo_and_is_deterministic() -> None:
    thin = depth_budget({"G": (0.1, 0.05, 0.7)}, radius_mm=20.0)
    milk = depth_budget({"G": (1.84, 1.80, 0.96)}, radius_mm=20.0)
    darker = depth_budget({"G": (1.84, 1.60, 0.96)}, radius_mm=20.0)
    assert thin.max_depth < darker.max_depth < milk.max_depth
    assert 60 < milk.scatterings["G"] < 400 and milk.truncated["G"] <= 0.01 and not milk.capped
    assert milk == depth_budget({"G": (1.84, 1.80, 0.96)}, radius_mm=20.0), "same seed, same budget"
    assert depth_budget({"R": (0.3, 0.0, 0.0)}, radius_mm=20.0).max_depth == SURFACE_EVENTS, "no scattering"
    # a lossless, dense medium outgrows a small cap: capped, and the bound it leaves is reported
    capped = depth_budget({"G": (20.0, 20.0, 0.0)}, radius_mm=20.0, max_depth=64)
    assert capped.capped and capped.max_depth == 64 and capped.truncated["G"] > 0.01


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"radius_mm": 0.0}, r"radius_mm = 0.0 must be positive"),
    ({"radius_mm": 20.0, "tolerance": 1.5}, r"tolerance = 1.5 must lie in \(0, 1\)"),
    ({"radius_mm": 20.0, "max_depth": 4}, r"max_depth = 4 must be an integer > 8"),
])
def test_bad_arguments_are_named(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        depth_budget({"G": (1.0, 0.9, 0.5)}, **kwargs)


def test_a_render_at_the_budget_depth_loses_at_most_the_tolerance() -> None:
    """Same seed: the paths agree up to the cut, so the brightness lost is the truncation's alone."""
    hg = HenyeyGreenstein(0.8)
    media = {c: (hg, 0.5, 0.49) for c in "RGB"}  # dense: optical radius 12, albedo 0.98
    common = {"scene": "sphere", "width": 24, "height": 24, "samples": 16, "seed": 3, "denoise": False}
    auto = render_preview(media, max_depth="auto", **common)
    assert any("from the energy budget" in n for n in auto.notes) and SURFACE_EVENTS < auto.max_depth < 1024
    full = render_preview(media, max_depth=1024, **common)
    short = render_preview(media, max_depth=6, **common)
    lost = 1.0 - auto.image.mean() / full.image.mean()
    assert -1e-3 <= lost <= 0.01, lost
    assert 1.0 - short.image.mean() / full.image.mean() > 0.02, "a cut far too early darkens: the check can fail"
