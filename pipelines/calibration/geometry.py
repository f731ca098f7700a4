"""Camera-to-screen geometry from one photograph of a chessboard lying on the screen.

1. The image (RAW through LibRaw, or a linear TIFF/EXR/PNG) becomes one grey plane: each CFA
   channel divided by its own bright level, so that a neutral board shows no colour mosaic, at the
   sensor's full resolution (no demosaicing).
2. OpenCV's ``findChessboardCornersSB`` finds the inner corners with sub-pixel accuracy.  When the
   full pattern is not found, a second search for any grid of at least 4×4 corners tells why: no
   board, a board cut by the frame edge, or a ``pattern`` that does not match the board.
3. The mapping (:class:`phasecat.schemas.ScreenMapping`): normalised pixel coordinates about the
   image centre, the Brown–Conrady distortion (radial k1…k3, tangential p1, p2) and a general plane
   homography, fitted by least squares on the reprojection error of the corners (pixels).  The
   number of distortion terms is chosen by the Bayesian information criterion among 1–3 radial
   terms, with and without the tangential pair, so that a clean lens is not over-fitted and a
   complex one is not under-fitted.  The residual is reported in mm on the screen (the corners
   mapped through the fitted inverse, against the board) and in pixels.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phasecat.schemas import CHANNELS, ScreenMapping

from .._hashing import file_sha256_or_none
from .lens import distort, local_pitch_mm, pixels_to_screen

__all__ = [
    "GeometryCalibration",
    "calibrate_geometry",
    "detect_chessboard",
    "fit_screen_mapping",
    "frame_to_grey",
    "parse_pattern",
]

#: Refuse a fit whose rms reprojection error exceeds this (px): corners of a flat, sharp board are
#: found to a few hundredths of a pixel.
MAX_RMS_PX = 0.5
#: ... or whose worst corner is this far off (px).
MAX_CORNER_PX = 2.0
#: Longest side of the image the corner detector sees (px); larger frames are reduced for it.
DETECT_MAX_SIDE = 2400
#: Smallest grid the diagnostic search accepts as "a board" (3×3 grids turn up in plain noise).
_PROBE = (4, 4)


@dataclass
class GeometryCalibration:
    """A fitted mapping with what it rests on."""

    mapping: ScreenMapping
    corners_px: np.ndarray  # (n, 2) detected corners
    board_mm: np.ndarray  # (n, 2) their positions on the board
    residual_mm: np.ndarray  # (n, 2) mapped corner − board position
    model_choice: list[dict[str, Any]] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)


def parse_pattern(text: str | Sequence[int]) -> tuple[int, int]:
    """``"11x8"`` → (11, 8): inner corners per row (columns) and per column (rows)."""
    if isinstance(text, str):
        try:
            a, b = (int(v) for v in text.lower().replace("×", "x").split("x"))
        except ValueError:
            raise ValueError(f"pattern must be COLSxROWS inner corners, e.g. 11x8, got {text!r}") from None
    else:
        a, b = (int(v) for v in text)
    if a < 3 or b < 3:
        raise ValueError(f"pattern must have at least 3x3 inner corners, got {a}x{b}")
    return a, b


def frame_to_grey(frame: Any) -> np.ndarray:
    """A decoded frame (:class:`RawFrame` / :class:`LinearFrame`) → float32 grey plane (H, W), each
    CFA channel scaled to the same bright level (its 95th percentile)."""
    from phasecat.pipelines.rawio import LinearFrame, RawFrame

    if isinstance(frame, RawFrame):
        v = frame.linear()
        out = np.zeros(v.shape, np.float32)
        for c in np.unique(frame.channel_map):
            m = frame.channel_map == c
            top = float(np.percentile(v[m], 95))
            if not top > 0:
                raise ValueError(f"{frame.source}: channel {CHANNELS[int(c)]} is dark: no board to see")
            out[m] = v[m] / top
        return out
    if isinstance(frame, LinearFrame):
        planes = np.asarray(frame.planes, np.float32)
        tops = np.percentile(planes.reshape(-1, planes.shape[2]), 95, axis=0)
        if not np.all(tops > 0):
            raise ValueError(f"{frame.source}: image is dark: no board to see")
        return np.asarray((planes / tops[None, None, :]).mean(axis=2), np.float32)
    raise ValueError(f"expected a decoded frame, got {type(frame).__name__}")


def _to_uint8(grey: np.ndarray) -> np.ndarray:
    lo, hi = np.percentile(grey, [0.5, 99.5])
    if not hi > lo:
        raise ValueError("image has no contrast: no chessboard to find")
    return np.asarray(np.clip((grey - lo) / (hi - lo) * 255.0, 0, 255), np.uint8)


def detect_chessboard(grey: np.ndarray, pattern: tuple[int, int], *, source: str = "image") -> np.ndarray:
    """Inner corners (n, 2) in pixels (x = column, y = row; pixel centres at integers), row by row of
    the pattern, sub-pixel.

    Raises:
        ValueError: the cause — no board; a board only partly in the frame; a board whose number of
            inner corners differs from ``pattern``.
    """
    import cv2

    full = _to_uint8(grey)
    # detection on a view of at most DETECT_MAX_SIDE px (a 24 MP frame is slow and gains nothing);
    # the saddle refinement then runs on the full-resolution grey plane
    factor = max(1, int(math.ceil(max(full.shape) / DETECT_MAX_SIDE)))
    img = full if factor == 1 else cv2.resize(full, (full.shape[1] // factor, full.shape[0] // factor),
                                              interpolation=cv2.INTER_AREA)

    def up(c: np.ndarray) -> np.ndarray:
        # INTER_AREA: output pixel centre i ↔ input (i + 0.5)·factor − 0.5
        return (np.asarray(c, np.float64).reshape(-1, 2) + 0.5) * factor - 0.5

    flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    cols, rows = pattern
    ok, corners = cv2.findChessboardCornersSB(img, (cols, rows), flags=flags)
    if ok and corners is not None and len(corners) == cols * rows:
        return _refine(grey, up(corners), cols)
    ok, corners = cv2.findChessboardCorners(img, (cols, rows), flags=cv2.CALIB_CB_ADAPTIVE_THRESH)
    if ok and corners is not None and len(corners) == cols * rows:
        return _refine(grey, up(corners), cols)
    # why not: look for any board, as large as it is
    ok, found, meta = cv2.findChessboardCornersSBWithMeta(img, _PROBE, flags=flags | cv2.CALIB_CB_LARGER)
    if not ok or found is None or meta is None:
        raise ValueError(f"{source}: no chessboard found in the image (looked for {cols}x{rows} inner corners)")
    pts = up(found)
    gr, gc = (int(v) for v in np.asarray(meta).shape[:2])
    if (gc, gr) == (cols, rows):
        return _refine(grey, pts, cols)
    if (gr, gc) == (cols, rows):
        return _refine(grey, pts.reshape(gr, gc, 2).transpose(1, 0, 2).reshape(-1, 2), cols)
    h, w = img.shape
    spacing = float(np.median(np.hypot(*np.diff(pts.reshape(gr, gc, 2), axis=1).reshape(-1, 2).T))) if gc > 1 else 10.0
    edge = float(min(pts[:, 0].min(), pts[:, 1].min(), w - 1 - pts[:, 0].max(), h - 1 - pts[:, 1].max()))
    seen = f"{max(gr, gc)}x{min(gr, gc)}"
    if edge < 2.0 * spacing and (max(gr, gc) < max(cols, rows) or min(gr, gc) < min(cols, rows)):
        raise ValueError(
            f"{source}: the chessboard is only partly visible: it reaches the frame edge ({edge:.0f} px from it) "
            f"and only {seen} of its {cols}x{rows} inner corners are in the frame; move the board or the camera "
            "so that the whole board is seen"
        )
    raise ValueError(
        f"{source}: --pattern {cols}x{rows} does not match the board in the image, which has {seen} inner corners"
    )


def _refine(grey: np.ndarray, corners: np.ndarray, cols: int) -> np.ndarray:
    """Saddle-point refinement (``cornerSubPix``) on the linear grey plane, in a window of a quarter
    of the local square size: the SB detector alone is good to ~0.2 px, the saddle fit to a few
    hundredths."""
    import cv2

    grid = corners.reshape(-1, cols, 2)
    step = float(np.median(np.hypot(*np.diff(grid, axis=1).reshape(-1, 2).T)))
    half = int(np.clip(step / 4.0, 2, 15))
    img = np.ascontiguousarray(grey, np.float32)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 200, 1e-5)
    out = cv2.cornerSubPix(img, np.ascontiguousarray(corners, np.float32).reshape(-1, 1, 2), (half, half),
                           (-1, -1), crit)
    refined = np.asarray(out, np.float64).reshape(-1, 2)
    # a corner that wandered off by more than a quarter square is a refinement failure: keep the detection
    bad = np.hypot(*(refined - corners).T) > 0.25 * step
    refined[bad] = corners[bad]
    return refined


def _board_points(pattern: tuple[int, int], square_mm: float) -> np.ndarray:
    cols, rows = pattern
    j, i = np.mgrid[0:rows, 0:cols]
    return np.stack([i.ravel() * square_mm, j.ravel() * square_mm], axis=1).astype(np.float64)


@dataclass
class _Fit:
    radial: list[float]
    tangential: tuple[float, float]
    Hf: np.ndarray  # screen mm → normalised undistorted image
    rss: float
    n_params: int
    bic: float


def _fit_one(board: np.ndarray, xd: np.ndarray, Hf0: np.ndarray, n_radial: int, tangential: bool,
             sigma_norm: float) -> _Fit:
    from scipy.optimize import least_squares

    X = board[:, 0]
    Y = board[:, 1]

    def unpack(p: np.ndarray) -> tuple[np.ndarray, list[float], tuple[float, float]]:
        H = np.append(p[:8], 1.0).reshape(3, 3)
        k = list(p[8 : 8 + n_radial])
        t = (float(p[8 + n_radial]), float(p[9 + n_radial])) if tangential else (0.0, 0.0)
        return H, k, t

    def resid(p: np.ndarray) -> np.ndarray:
        H, k, t = unpack(p)
        w = H[2, 0] * X + H[2, 1] * Y + H[2, 2]
        x = (H[0, 0] * X + H[0, 1] * Y + H[0, 2]) / w
        y = (H[1, 0] * X + H[1, 1] * Y + H[1, 2]) / w
        dx, dy = distort(x, y, k, t)
        return np.concatenate([dx - xd[:, 0], dy - xd[:, 1]]) / sigma_norm

    p0 = np.concatenate([(Hf0 / Hf0[2, 2]).ravel()[:8], np.zeros(n_radial + (2 if tangential else 0))])
    res = least_squares(resid, p0, method="lm", x_scale="jac", xtol=1e-14, ftol=1e-14, max_nfev=20000)
    H, k, t = unpack(res.x)
    rss = float(np.sum(res.fun**2))
    n = res.fun.size
    npar = p0.size
    bic = n * math.log(max(rss / n, 1e-300)) + npar * math.log(n)
    return _Fit(k, t, H, rss, npar, bic)


def fit_screen_mapping(
    corners_px: np.ndarray,
    board_mm: np.ndarray,
    *,
    image_size: tuple[int, int],
    radial_terms: int | None = None,
    tangential: bool | None = None,
) -> tuple[ScreenMapping, list[dict[str, Any]]]:
    """Fit the mapping to corners (n, 2, px) at board positions (n, 2, mm).

    ``radial_terms`` (1–3) and ``tangential`` fix the model; None (default) chooses by BIC.
    Returns the mapping (residuals filled in) and the table of models tried.
    """
    import cv2

    c = np.asarray(corners_px, np.float64)
    b = np.asarray(board_mm, np.float64)
    if c.shape != b.shape or c.ndim != 2 or c.shape[1] != 2 or c.shape[0] < 12:
        raise ValueError(f"need ≥ 12 corners as (n, 2) arrays of equal shape, got {c.shape} and {b.shape}")
    w, h = (int(v) for v in image_size)
    centre = ((w - 1) / 2.0, (h - 1) / 2.0)
    scale = 0.5 * math.hypot(w, h)  # normalised radius 1 at the image corners
    xd = (c - np.array(centre)) / scale
    Hf0, _ = cv2.findHomography(b, xd, 0)
    if Hf0 is None:
        raise ValueError("chessboard corners are degenerate (collinear): no homography")
    sigma_norm = 0.05 / scale  # a nominal corner accuracy: only scales the BIC's χ², not the choice
    candidates = [(nr, tg) for tg in (False, True) for nr in (1, 2, 3)]
    if radial_terms is not None:
        if radial_terms not in (0, 1, 2, 3):
            raise ValueError(f"radial_terms must be 0–3, got {radial_terms!r}")
        candidates = [(nr, tg) for nr, tg in candidates if nr == radial_terms] or [(0, False), (0, True)]
    if tangential is not None:
        candidates = [(nr, tg) for nr, tg in candidates if tg == tangential]
    fits = [(nr, tg, _fit_one(b, xd, Hf0, nr, tg, sigma_norm)) for nr, tg in candidates]
    choice = [{"radial_terms": nr, "tangential": tg, "rms_px": math.sqrt(f.rss / (2 * len(b))) * 0.05,
               "bic": f.bic} for nr, tg, f in fits]
    nr, tg, best = min(fits, key=lambda t: t[2].bic)
    for row in choice:
        row["chosen"] = row["radial_terms"] == nr and row["tangential"] == tg
    H = np.linalg.inv(best.Hf)
    H = H / H[2, 2]
    rms_px = math.sqrt(best.rss / (2 * len(b))) * 0.05
    mapping = ScreenMapping(
        image_size=(w, h), center_px=centre, scale_px=scale, radial=[float(v) for v in best.radial],
        tangential=best.tangential, homography=H.tolist(), residual_rms_mm=0.0, residual_max_mm=0.0,
        residual_rms_px=rms_px, n_points=int(len(b)), pitch_center_mm=1.0,
        board_region_px=(float(c[:, 0].min()), float(c[:, 1].min()), float(c[:, 0].max()), float(c[:, 1].max())),
    )
    X, Y = pixels_to_screen(mapping, c[:, 0], c[:, 1])
    d = np.hypot(X - b[:, 0], Y - b[:, 1])
    pitches = [local_pitch_mm(mapping, u, v) for u, v in
               [centre, (0, 0), (w - 1, 0), (0, h - 1), (w - 1, h - 1)]]
    mapping = mapping.model_copy(update={
        "residual_rms_mm": float(np.sqrt(np.mean(d**2))), "residual_max_mm": float(d.max()),
        "pitch_center_mm": pitches[0], "pitch_corners_mm": pitches[1:],
    })
    return mapping, choice



def calibrate_geometry(
    image: Any,
    *,
    pattern: str | tuple[int, int],
    square_mm: float,
    max_rms_px: float = MAX_RMS_PX,
    max_corner_px: float = MAX_CORNER_PX,
    radial_terms: int | None = None,
    tangential: bool | None = None,
) -> GeometryCalibration:
    """Detect the board in ``image`` (path, bytes, array or decoded frame) and fit the mapping.

    Raises:
        ValueError: naming the cause — unreadable image, no board, board partly outside the frame,
            ``pattern`` not matching the board, a fit residual no flat sharp board gives.
    """
    from phasecat.pipelines.rawio import load_frame

    if not (isinstance(square_mm, (int, float)) and math.isfinite(square_mm) and square_mm > 0):
        raise ValueError(f"square_mm must be a positive number of millimetres, got {square_mm!r}")
    pat = parse_pattern(pattern)
    t0 = time.perf_counter()
    if isinstance(image, (str, os.PathLike)) and not Path(image).is_file():
        raise FileNotFoundError(f"calibration image not found: {os.fspath(image)!r}")
    frame = load_frame(image)
    source = getattr(frame, "source", "image")
    grey = frame_to_grey(frame)
    t1 = time.perf_counter()
    corners = detect_chessboard(grey, pat, source=source)
    t2 = time.perf_counter()
    board = _board_points(pat, float(square_mm))
    mapping, choice = fit_screen_mapping(corners, board, image_size=(grey.shape[1], grey.shape[0]),
                                         radial_terms=radial_terms, tangential=tangential)
    t3 = time.perf_counter()
    X, Y = pixels_to_screen(mapping, corners[:, 0], corners[:, 1])
    resid = np.stack([X - board[:, 0], Y - board[:, 1]], axis=1)
    # reprojection error per corner, px (through the fitted forward model)
    from .lens import screen_to_pixels

    uu, vv = screen_to_pixels(mapping, board[:, 0], board[:, 1])
    err_px = np.hypot(uu - corners[:, 0], vv - corners[:, 1])
    if mapping.residual_rms_px > max_rms_px or float(err_px.max()) > max_corner_px:
        raise ValueError(
            f"{source}: implausible fit residual: rms {mapping.residual_rms_px:.3g} px "
            f"({mapping.residual_rms_mm:.3g} mm), worst corner {float(err_px.max()):.3g} px; a flat, sharp board "
            f"gives under {max_rms_px:g} px rms — is the board bent, blurred or not lying on the screen?"
        )
    sha = file_sha256_or_none(image) if isinstance(image, (str, os.PathLike)) else None
    mapping = mapping.model_copy(update={"pattern": pat, "square_mm": float(square_mm), "image_sha256": sha})
    return GeometryCalibration(
        mapping=mapping, corners_px=corners, board_mm=board, residual_mm=resid, model_choice=choice,
        timings_s={"decode": t1 - t0, "detect": t2 - t1, "fit": t3 - t2, "total": t3 - t0},
    )


def plot_geometry(cal: GeometryCalibration, path: str | os.PathLike[str]) -> None:
    """Check plot: the detected corners on the image frame with their residual vectors (magnified),
    and the local pixel pitch over the frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = cal.mapping
    w, h = m.image_size
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    ax = axes[0]
    d = np.hypot(cal.residual_mm[:, 0], cal.residual_mm[:, 1])
    gain = 0.1 * max(w, h) / max(float(d.max()), 1e-9)
    ax.quiver(cal.corners_px[:, 0], cal.corners_px[:, 1], cal.residual_mm[:, 0] * gain, cal.residual_mm[:, 1] * gain,
              d, angles="xy", scale_units="xy", scale=1, cmap="viridis")
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_aspect("equal")
    ax.set_title(f"corner residuals (×{gain:.3g} px/mm): rms {m.residual_rms_mm * 1e3:.1f} µm, "
                 f"max {m.residual_max_mm * 1e3:.1f} µm", fontsize=9)
    ax.set_xlabel("x (px)")
    ax.set_ylabel("y (px)")
    gx, gy = np.meshgrid(np.linspace(0, w - 1, 33), np.linspace(0, h - 1, 23))
    from .lens import mapping_jacobian

    J = mapping_jacobian(m, gx, gy)
    pitch = np.sqrt(np.abs(np.linalg.det(J))) * 1e3
    ax = axes[1]
    im = ax.imshow(pitch, extent=(0, w, h, 0), cmap="magma")
    fig.colorbar(im, ax=ax, label="local pixel pitch (µm)")
    ax.set_title(f"pitch: centre {m.pitch_center_mm * 1e3:.2f} µm, corners "
                 f"{min(m.pitch_corners_mm) * 1e3:.2f}–{max(m.pitch_corners_mm) * 1e3:.2f} µm", fontsize=9)
    ax.set_xlabel("x (px)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
