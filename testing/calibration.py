"""A synthetic rig calibrated end to end (chessboard → mapping, flat field, reference bracket → T(θ)),
shared by the calibration loop tests and the calibration benchmark."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from phasecat.pipelines.calibration import PinholeCamera
from phasecat.pipelines.calibration.geometry import GeometryCalibration, calibrate_geometry
from phasecat.pipelines.calibration.screen import ScreenCalibration, calibrate_screen_response
from phasecat.pipelines.synth import (
    synthesize_campaign_frame,
    synthesize_chessboard_frame,
    synthesize_flat_frame,
    write_dng,
    write_frame_set,
)
from phasecat.schemas import RigCalibration

#: Liquid depth L and beam radius of the synthetic rigs, mm.
DEPTH, BEAM = 10.0, 0.5
BLACK = {"R": 512.0, "G": 512.0, "B": 512.0}


@dataclass
class CalibratedRig:
    geometry: GeometryCalibration
    screen: ScreenCalibration
    calibration: RigCalibration  # the mapping, without the screen response
    ref_frames: list[Path]
    t_geometry: float            # wall time of the geometry fit, s
    t_screen: float              # wall time of the screen-response fit, s


def calibrate_synthetic_rig(tmp: Path, cam: PinholeCamera, response: str, *, rig_id: str, seed: int) -> CalibratedRig:
    """Write ``board.dng`` (11×8 inner corners, 3.8 mm squares), ``flat.dng`` (8 frames) and the
    reference bracket ``ref*.dng`` (HG 0.5, σt = σs = 0.03 mm⁻¹, single scattering, screen response
    ``response``) of ``cam`` into ``tmp`` with seeds ``seed``, ``seed + 1``, ``seed + 2``, and
    calibrate the geometry from the board and T(θ) from the reference (flat-fielded)."""
    board = synthesize_chessboard_frame(cam, pattern=(11, 8), square_mm=3.8, seed=seed)
    write_dng(tmp / "board.dng", board.frames[0], cfa_pattern="RGGB", black_level=BLACK, white_level=16383,
              exposure_time_s=0.04)
    t0 = time.perf_counter()
    geo = calibrate_geometry(tmp / "board.dng", pattern="11x8", square_mm=3.8)
    t_geometry = time.perf_counter() - t0
    write_dng(tmp / "flat.dng", synthesize_flat_frame(cam, frames=8, seed=seed + 1), cfa_pattern="RGGB",
              black_level=BLACK, white_level=16383, exposure_time_s=0.04)
    ref = synthesize_campaign_frame(phase="hg:0.5", depth_mm=DEPTH, sigma_t=0.03, sigma_s=0.03, camera=cam,
                                    screen_response=response, exposures_s=[1 / 400, 1 / 25, 1 / 5], orders="single",
                                    beam_radius_mm=BEAM, seed=seed + 2)
    refw = write_frame_set(tmp / "ref.dng", ref)
    cal = RigCalibration(rig_id=rig_id, depth_mm=DEPTH, pixel_pitch_mm=geo.mapping.pitch_center_mm,
                         beam_radius_mm=BEAM, mapping=geo.mapping)
    t0 = time.perf_counter()
    sc = calibrate_screen_response([str(p) for p in refw.frames], calibration=cal, phase="hg:0.5", sigma_t=0.03,
                                   sigma_s=0.03, flat=tmp / "flat.dng", ms_correction="off")
    return CalibratedRig(geo, sc, cal, list(refw.frames), t_geometry, time.perf_counter() - t0)


def shape_error(theta: np.ndarray, values: np.ndarray, measured: np.ndarray, truth: Any) -> tuple[np.ndarray, np.ndarray]:
    """(θ, |p/p_true·c − 1|) over the measured 5°–55°, c the geometric-mean scale."""
    m = measured & (theta >= math.radians(5)) & (theta <= math.radians(55))
    q = values[m] / truth.pdf(theta[m])
    return theta[m], np.abs(q * math.exp(-float(np.mean(np.log(q)))) - 1.0)
