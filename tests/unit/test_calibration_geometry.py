"""Geometry calibration: chessboard → image-to-screen mapping, through a camera with distortion,
tilt and vignetting; and the refusals of bad calibration images."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from phasecat.pipelines.calibration import PinholeCamera
from phasecat.pipelines.calibration.geometry import calibrate_geometry
from phasecat.pipelines.calibration.lens import distort, pixels_to_screen, screen_to_pixels, undistort
from phasecat.pipelines.synth import synthesize_chessboard_frame, write_dng

SQUARE = 3.8
PATTERN = (11, 8)


def _camera(**kw: object) -> PinholeCamera:
    base: dict[str, object] = dict(width=600, height=400, pitch_mm=0.08, distance_mm=300.0, tilt_deg=2.5,
                                   distortion_corner=-0.03, vignetting="cos4")
    base.update(kw)
    return PinholeCamera(**base)  # type: ignore[arg-type]


def _write(tmp: Path, name: str, frame: np.ndarray) -> Path:
    path = tmp / name
    write_dng(path, frame, cfa_pattern="RGGB", black_level={"R": 512, "G": 512, "B": 512}, white_level=16383,
              exposure_time_s=0.04, camera_model="test")
    return path


@pytest.fixture(scope="module")
def board(tmp_path_factory: pytest.TempPathFactory) -> tuple[PinholeCamera, dict, Path]:
    cam = _camera()
    fs = synthesize_chessboard_frame(cam, pattern=PATTERN, square_mm=SQUARE, seed=3)
    return cam, fs.truth, _write(tmp_path_factory.mktemp("geo"), "board.dng", fs.frames[0])


def test_lens_inverse_round_trip() -> None:
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-0.8, 0.8, (2, 1000))
    k, t = (-0.05, 0.01, -0.002), (1e-3, -5e-4)
    xd, yd = distort(x, y, k, t)
    xu, yu = undistort(xd, yd, k, t)
    assert np.max(np.abs(xu - x)) < 1e-12 and np.max(np.abs(yu - y)) < 1e-12


def test_camera_corner_distortion_is_three_percent() -> None:
    cam = _camera(tilt_deg=0.0)
    k1, k2, _ = cam.radial
    rc2 = (0.5 * math.hypot(600, 400) / cam.focal_px) ** 2
    assert k1 * rc2 + k2 * rc2**2 == pytest.approx(-0.03, rel=1e-12)
    # the exact mapping of the camera round-trips through the ScreenMapping representation
    m = cam.as_mapping()
    u, v = np.meshgrid(np.linspace(0, 599, 7), np.linspace(0, 399, 5))
    X, Y = pixels_to_screen(m, u, v)
    X2, Y2 = cam.pixels_to_screen(u, v)
    assert np.max(np.hypot(X - X2, Y - Y2)) < 1e-9
    uu, vv = screen_to_pixels(m, X, Y)
    assert np.max(np.hypot(uu - u, vv - v)) < 1e-8


def _truth_on_board(cam: PinholeCamera, truth: dict, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    b = truth["board"]
    ox, oy = b["origin_mm"]
    a = math.radians(b["angle_deg"])
    X, Y = cam.pixels_to_screen(u, v)
    return np.stack([math.cos(a) * (X - ox) + math.sin(a) * (Y - oy), -math.sin(a) * (X - ox) + math.cos(a) * (Y - oy)],
                    axis=-1)


def test_geometry_fit_residual_and_truth(board: tuple[PinholeCamera, dict, Path]) -> None:
    cam, truth, path = board
    cal = calibrate_geometry(path, pattern="11x8", square_mm=SQUARE)
    m = cal.mapping
    assert m.n_points == 88
    assert m.residual_rms_mm < 0.05 and m.residual_max_mm < 0.05
    assert m.residual_rms_px < 0.2
    # pitch: the nominal 0.08 mm at the centre, larger at the corners (barrel distortion)
    assert m.pitch_center_mm == pytest.approx(0.08, rel=0.01)
    assert min(m.pitch_corners_mm) > 1.04 * m.pitch_center_mm
    # against the camera's truth over the whole frame, up to the board's rigid placement
    u, v = np.meshgrid(np.linspace(0, 599, 31), np.linspace(0, 399, 21))
    B = _truth_on_board(cam, truth, u, v).reshape(-1, 2)
    A = np.stack(pixels_to_screen(m, u, v), axis=-1).reshape(-1, 2)
    ca, cb = A.mean(0), B.mean(0)
    U, _, Vt = np.linalg.svd((A - ca).T @ (B - cb))
    R = (U @ Vt).T
    err = np.hypot(*((A - ca) @ R.T + cb - B).T)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert float(err.max()) < 0.05
    # a nominal single pitch is off by far more than that at the frame corners
    nominal = (np.stack([u, v], axis=-1).reshape(-1, 2) - [299.5, 199.5]) * m.pitch_center_mm
    cn, = [nominal.mean(0)]
    U, _, Vt = np.linalg.svd((nominal - cn).T @ (B - cb))
    R2 = (U @ Vt).T
    assert float(np.hypot(*((nominal - cn) @ R2.T + cb - B).T).max()) > 0.5


def test_refuses_image_without_board(tmp_path: Path) -> None:
    cam = _camera()
    from phasecat.pipelines.synth import synthesize_flat_frame

    path = _write(tmp_path, "flat.dng", synthesize_flat_frame(cam, seed=1))
    with pytest.raises(ValueError, match="no chessboard found"):
        calibrate_geometry(path, pattern="11x8", square_mm=SQUARE)


def test_refuses_board_at_frame_edge(tmp_path: Path) -> None:
    cam = _camera()
    fs = synthesize_chessboard_frame(cam, pattern=PATTERN, square_mm=SQUARE, origin_mm=(-12.0, -14.0), seed=2)
    path = _write(tmp_path, "edge.dng", fs.frames[0])
    with pytest.raises(ValueError, match="only partly visible"):
        calibrate_geometry(path, pattern="11x8", square_mm=SQUARE)


def test_refuses_wrong_pattern(board: tuple[PinholeCamera, dict, Path]) -> None:
    _, _, path = board
    with pytest.raises(ValueError, match=r"--pattern 9x6 does not match the board.*11x8"):
        calibrate_geometry(path, pattern="9x6", square_mm=SQUARE)


def test_refuses_implausible_residual(board: tuple[PinholeCamera, dict, Path]) -> None:
    _, _, path = board
    with pytest.raises(ValueError, match="implausible fit residual"):
        calibrate_geometry(path, pattern="11x8", square_mm=SQUARE, max_rms_px=0.001)


def test_refuses_bad_arguments(board: tuple[PinholeCamera, dict, Path]) -> None:
    _, _, path = board
    with pytest.raises(ValueError, match="square_mm"):
        calibrate_geometry(path, pattern="11x8", square_mm=-1)
    with pytest.raises(ValueError, match="pattern"):
        calibrate_geometry(path, pattern="11", square_mm=SQUARE)


def test_large_frames_detect_on_a_reduced_view(board: tuple[PinholeCamera, dict, Path],
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """Frames larger than the detector's view are found on a reduced copy and refined at full resolution."""
    from phasecat.pipelines.calibration import geometry

    _, _, path = board
    full = calibrate_geometry(path, pattern="11x8", square_mm=SQUARE)
    monkeypatch.setattr(geometry, "DETECT_MAX_SIDE", 300)
    reduced = calibrate_geometry(path, pattern="11x8", square_mm=SQUARE)
    assert reduced.mapping.residual_rms_mm < 0.05
    assert np.max(np.hypot(*(reduced.corners_px - full.corners_px).T)) < 0.05
