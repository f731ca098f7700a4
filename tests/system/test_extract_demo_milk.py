"""The demo's milk at the frame corners (θ ≈ 45–56°): why it leans high, and that σ bounds it.

The demo's milk (Mie 1 µm, σt·L = 0.14 at L = 30 mm, a 84 mm × 63 mm screen) comes out a few per
cent high at the last measured angles.  Two parts, both shown here on its own geometry (G channel):

* without any multiple scattering (a single-scattering frame, no correction) the curve already leans
  high there: the corners hold only partial annuli, the last nodes of the inverse rest on few bins;
* on all-orders frames the multiple-scattering correction leaves a lean of the same size or smaller:
  the frame's own Monte Carlo E_ms (the demo traces 2 M photons; its three rigs share one simulated
  screen) and the correction's traces move it by a few per cent either way — with extract-1.4.0's
  schedule the demo's frame leans 2 % at the corners and one traced with 4× the photons 5 %, with the
  schedule before it 7 % and 5 %.

Either way the lean stays within the stated 3σ, and below the single-scattering frame's own.  See docs/design-notes.md (dense media).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from phasecat.pipelines import synth
from phasecat.pipelines.extract import extract_frame_set
from phasecat.schemas import Channel, ChannelCoefficients, ExtractionOptions, RigCalibration
from phasecat.services.demo_campaign import EXPOSURES_S, MEDIA, RIGS

pytestmark = pytest.mark.slow

MILK = next(m for m in MEDIA if m.slug == "milk-diluted")
RIG = RIGS[0]
CORNER_DEG = 45.0


def _corner(tmp: Path, orders: str, ms: str, **ms_kw: int) -> tuple[np.ndarray, np.ndarray]:
    """(relative error, z-score) at the measured angles ≥ CORNER_DEG of the demo's milk, G channel."""
    w, h = RIG.size
    fs = synth.synthesize_campaign_frame(
        phase=MILK.phase, depth_mm=RIG.depth_mm, sigma_t=MILK.sigma_t, sigma_s=MILK.sigma_s,
        pixel_pitch_mm=RIG.pixel_pitch_mm, size=RIG.size, center_px=(w / 2 - 9.3, h / 2 + 6.6),
        exposures_s=EXPOSURES_S, seed=7, orders=orders, **ms_kw,
    )
    files = synth.write_frame_set(tmp / f"{orders}-{ms_kw.get('ms_photons', 0)}.dng", fs)
    cal = RigCalibration(rig_id=RIG.rig_id, depth_mm=RIG.depth_mm, pixel_pitch_mm=RIG.pixel_pitch_mm,
                         beam_radius_mm=0.5, read_noise_dn=2.0, gain_e_per_dn=3.0)
    coef = {Channel(c): ChannelCoefficients(sigma_t=a, sigma_s=b)
            for c, a, b in zip("RGB", MILK.sigma_t, MILK.sigma_s, strict=True)}
    res = extract_frame_set(list(files.frames), calibration=cal, coefficients=coef,
                            options=ExtractionOptions(ms_correction=ms, channels=["G"]))
    t = res.table("G")
    th = t.theta_array()
    truth = fs.truth["phase"]["G"]
    p_true = np.interp(th, truth["theta"], truth["values"])
    v = t.values_array()
    s = np.asarray(t.sigma, float)
    use = np.asarray(t.measured, bool) & (np.degrees(th) >= CORNER_DEG)
    assert use.sum() >= 5
    return v[use] / p_true[use] - 1.0, (v[use] - p_true[use]) / s[use]


def test_corner_lean_is_bounded_and_rests_on_the_partial_annuli(tmp_path: Path) -> None:
    rel_single, z_single = _corner(tmp_path, "single", "off")
    rel_demo, z_demo = _corner(tmp_path, "all", "auto", ms_photons=2_000_000, ms_seed=5)
    rel_more, z_more = _corner(tmp_path, "all", "auto", ms_photons=8_000_000, ms_seed=5)
    msg = f"single {rel_single.round(3)}, demo {rel_demo.round(3)}, 4× photons {rel_more.round(3)}"
    # the lean is already there without multiple scattering ...
    assert rel_single[-3:].mean() > 0, msg
    # ... the all-orders frames, corrected, lean no more than that (within 1 % of it) ...
    assert max(rel_demo[-3:].mean(), rel_more[-3:].mean()) <= rel_single[-3:].mean() + 0.01, msg
    # ... and the stated uncertainty holds all of it
    for z in (z_single, z_demo, z_more):
        assert np.all(np.abs(z) <= 3.0), f"{msg}; z {z.round(2)}"
