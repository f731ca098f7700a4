"""The camera gain estimated from the halo's shot noise (pipelines/extract/noise.py).

Synthetic brackets of a known gain (e⁻/DN) go through the real decoder and front end; the estimate
must find the gain within 10 % (the residual scatter holds only shot and read noise here, so the
estimate's small downward bias stays well inside that), and an extraction without a gain in the
calibration must state a level σ like the one it states with the true gain.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from phasecat.pipelines.extract import extract_frame_set
from phasecat.pipelines.extract.frames import decode
from phasecat.pipelines.extract.frontend import front_end
from phasecat.pipelines.extract.noise import GAIN_RING_GAP_MM, GAIN_RING_MM, estimate_gain
from phasecat.pipelines.synth import synthesize_campaign_frame, write_frame_set
from phasecat.schemas import Channel, ChannelCoefficients, ExtractionOptions, RigCalibration

L_MM, TAU = 50.0, 0.1


def _capture(e_per_dn: float, tmp: Path) -> list[Path]:
    """A bracket of DNG files (read back through LibRaw, black and white levels from the files)."""
    cap = synthesize_campaign_frame(phase="hg:0.85", depth_mm=L_MM, sigma_t=TAU / L_MM, sigma_s=0.9 * TAU / L_MM,
                                    pixel_pitch_mm=0.1, size=(700, 500), exposures_s=(1 / 2000, 1 / 100, 1 / 5),
                                    seed=4, e_per_dn=e_per_dn)
    return [Path(p) for p in write_frame_set(tmp / "capture.dng", cap).frames]


@pytest.mark.parametrize("e_per_dn", [1.5, 6.0])
def test_gain_from_the_halo_shot_noise(e_per_dn: float, tmp_path: Path) -> None:
    frames = _capture(e_per_dn, tmp_path)
    calibration = RigCalibration(rig_id="t", depth_mm=L_MM, pixel_pitch_mm=0.1, beam_radius_mm=0.5)
    decoded = decode(frames, channels=["G"])
    fe = front_end(decoded, calibration, channels=["G"], margin=0.0, dark=None, flat=None, roi_radius_mm=None,
                   radial_bin_mm=None)
    est = estimate_gain(fe.mosaic, center=fe.center, pitch_mm=fe.pitch_mm, bin_mm=fe.bin_mm,
                        r_lo_mm=fe.spot_mm + GAIN_RING_GAP_MM, r_hi_mm=fe.spot_mm + GAIN_RING_GAP_MM + GAIN_RING_MM,
                        channels=tuple(fe.profiles))
    assert est is not None and est.annuli >= 5
    assert est.e_per_dn == pytest.approx(e_per_dn, rel=0.10), est


def test_extraction_without_a_gain_states_the_level_sigma_the_gain_gives(tmp_path: Path) -> None:
    frames = _capture(3.0, tmp_path)
    coefficients = {Channel.G: ChannelCoefficients(sigma_t=TAU / L_MM, sigma_s=0.9 * TAU / L_MM)}
    levels = {}
    for label, extra in (("given", {"gain_e_per_dn": 3.0, "read_noise_dn": 2.0}), ("absent", {})):
        calibration = RigCalibration(rig_id="t", depth_mm=L_MM, pixel_pitch_mm=0.1, beam_radius_mm=0.5, **extra)
        res = extract_frame_set(frames, calibration=calibration, coefficients=coefficients,
                                options=ExtractionOptions(channels=["G"]))
        levels[label] = res.table("G").level_rel_sigma
        if label == "absent":
            assert "gain_estimated" in {f.code for f in res.quality_flags}
        t = res.table("G")
        assert np.all(np.isfinite(np.asarray(t.sigma)))
    assert levels["given"] is not None and levels["absent"] is not None
    assert 0.7 < levels["absent"] / levels["given"] < 1.5, levels
