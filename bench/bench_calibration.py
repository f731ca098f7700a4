"""Rig calibration benchmark: calibration time, and the extraction error with and without the
calibration on the same frames.

Two simulated rigs (camera 300 mm under the screen):
  A — 3 % barrel distortion at the corners, 2.5° tilt, cos⁴ vignetting, T(θ) = 1 − 0.3 sin²θ;
  B — 4 % distortion with a k2 of the other sign, a principal point 6 px off centre, tangential
      distortion, 3° tilt about another axis, cos⁴ vignetting, T(θ) = cos^0.6 θ.
Per rig: one chessboard frame → mapping; one reference (HG 0.5, known) bracket → T(θ); two unknown
samples (two-lobe HG, HG 0.8) extracted with the calibration and with one nominal pitch and no
response (both with the flat field).  Shape error = |p/p_true·c − 1| over 5°–55°, c the geometric
mean scale.

Writes ``docs/benchmarks/calibration.md`` and the plots of ``docs/calibration.md``
(``docs/calibration/*.png``).  Run: ``python -m bench.bench_calibration``.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from phasecat.pipelines.calibration import PinholeCamera  # noqa: E402
from phasecat.pipelines.calibration.geometry import plot_geometry  # noqa: E402
from phasecat.pipelines.calibration.response import parse_screen_response  # noqa: E402
from phasecat.pipelines.calibration.screen import plot_screen_response  # noqa: E402
from phasecat.pipelines.extract import extract_frame_set  # noqa: E402
from phasecat.pipelines.phase import parse_phase_spec  # noqa: E402
from phasecat.pipelines.synth import (  # noqa: E402
    synthesize_campaign_frame,
    write_frame_set,
)
from phasecat.schemas import Channel, ChannelCoefficients, ExtractionOptions, RigCalibration  # noqa: E402
from phasecat.testing.calibration import BEAM, DEPTH, calibrate_synthetic_rig, shape_error  # noqa: E402

OUT_MD = ROOT / "docs" / "benchmarks" / "calibration.md"
PLOTS = ROOT / "docs" / "calibration"
SAMPLES = ["2hg:0.8,0.85,-0.3", "hg:0.8"]

RIGS: dict[str, tuple[PinholeCamera, str]] = {
    "A": (PinholeCamera(width=600, height=400, pitch_mm=0.08, tilt_deg=2.5, distortion_corner=-0.03,
                        vignetting="cos4", screen_center_mm=(0.4, -0.3)), "1-0.3sin2"),
    "B": (PinholeCamera(width=600, height=400, pitch_mm=0.08, tilt_deg=3.0, tilt_azimuth_deg=110.0,
                        distortion_corner=-0.04, k2_ratio=-0.25, tangential=(2e-4, -1.5e-4),
                        principal_offset_px=(6.0, -4.0), vignetting="cos4"), "cos:0.6"),
}


def run_rig(name: str, cam: PinholeCamera, response: str, tmp: Path) -> dict[str, Any]:
    out: dict[str, Any] = {"name": name, "response": response}
    rig = calibrate_synthetic_rig(tmp, cam, response, rig_id=name, seed=11)
    geo, sc, cal = rig.geometry, rig.screen, rig.calibration
    out["t_geometry"] = rig.t_geometry
    out["geometry"] = geo
    # mapping against the camera's truth over the whole frame (up to the board's rigid placement)
    u, v = np.meshgrid(np.linspace(0, cam.width - 1, 41), np.linspace(0, cam.height - 1, 27))
    from phasecat.pipelines.calibration.lens import pixels_to_screen

    A = np.stack(pixels_to_screen(geo.mapping, u, v), axis=-1).reshape(-1, 2)
    B = np.stack(cam.pixels_to_screen(u, v), axis=-1).reshape(-1, 2)
    ca, cb = A.mean(0), B.mean(0)
    U, _, Vt = np.linalg.svd((A - ca).T @ (B - cb))
    out["map_err_max"] = float(np.hypot(*((A - ca) @ (U @ Vt) + cb - B).T).max())
    out["t_screen"] = rig.t_screen
    out["screen"] = sc
    truth_t, _ = parse_screen_response(response)
    r = sc.response
    th, tv, ts = (np.asarray(x) for x in (r.theta, r.values, r.sigma))
    m = (th >= r.theta_min) & (th <= r.theta_max)
    out["T_range"] = (math.degrees(r.theta_min), math.degrees(r.theta_max))
    out["T_inside2"] = float(np.mean(np.abs(tv[m] - truth_t(th[m])) <= 2 * ts[m]))
    out["T_inside1"] = float(np.mean(np.abs(tv[m] - truth_t(th[m])) <= ts[m]))
    out["T_maxdev"] = float(np.max(np.abs(tv[m] - truth_t(th[m]))))
    full = cal.model_copy(update={"screen_response": r})
    nominal = RigCalibration(rig_id=name, depth_mm=DEPTH, pixel_pitch_mm=cam.pitch_mm, beam_radius_mm=BEAM)
    coef = {Channel(c): ChannelCoefficients(sigma_t=0.05, sigma_s=0.04) for c in "RGB"}
    opts = ExtractionOptions(ms_correction="off")
    rows = []
    curves: dict[str, Any] = {}
    for k, spec in enumerate(SAMPLES):
        fs = synthesize_campaign_frame(phase=spec, depth_mm=DEPTH, sigma_t=0.05, sigma_s=0.04, camera=cam,
                                       screen_response=response, exposures_s=[1 / 400, 1 / 25], orders="single",
                                       beam_radius_mm=BEAM, seed=20 + k)
        frames = [str(p) for p in write_frame_set(tmp / f"s{k}.dng", fs).frames]
        truth = parse_phase_spec(spec)
        res: dict[str, Any] = {}
        for label, c in (("calibrated", full), ("nominal", nominal)):
            t0 = time.perf_counter()
            result = extract_frame_set(frames, calibration=c, options=opts, coefficients=coef, flat=tmp / "flat.dng")
            dt = time.perf_counter() - t0
            errs = [shape_error(t.theta_array(), t.values_array(), np.asarray(t.measured), truth) for t in result.channels]
            e = np.concatenate([x[1] for x in errs])
            big = np.concatenate([x[1][x[0] > math.radians(40)] for x in errs])
            res[label] = {"median": float(np.median(e)), "p90": float(np.percentile(e, 90)),
                          "max40": float(big.max()), "time": dt}
            curves[(spec, label)] = errs[1]  # G
        rows.append((spec, res))
    out["rows"] = rows
    out["curves"] = curves
    out["truth_T"] = truth_t
    return out


def plot_errors(results: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5.2 * len(results), 3.8), sharey=True)
    for ax, res in zip(np.atleast_1d(axes), results, strict=True):
        for i, spec in enumerate(SAMPLES):
            for label, ls in (("calibrated", "-"), ("nominal", "--")):
                th, e = res["curves"][(spec, label)]
                ax.semilogy(np.degrees(th), np.maximum(e, 1e-4), ls, color=f"C{i}", label=f"{spec}, {label}")
        ax.axhline(0.02, color="0.6", lw=0.8)
        ax.set_xlabel("θ (°)")
        ax.set_title(f"rig {res['name']}: shape error, G channel", fontsize=9)
    np.atleast_1d(axes)[0].set_ylabel("|p/p_true·c − 1|")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    PLOTS.mkdir(parents=True, exist_ok=True)
    results = []
    with tempfile.TemporaryDirectory() as d:
        for name, (cam, response) in RIGS.items():
            sub = Path(d) / name
            sub.mkdir()
            res = run_rig(name, cam, response, sub)
            results.append(res)
            plot_geometry(res["geometry"], PLOTS / f"geometry_{name}.png")
            plot_screen_response(res["screen"].response, PLOTS / f"screen_response_{name}.png", truth=res["truth_T"],
                                 title=f"rig {name}: T(θ) from an HG 0.5 reference (truth {res['response']})")
    plot_errors(results, PLOTS / "shape_error.png")
    lines = [
        "## Rig calibration",
        "",
        "Two simulated rigs seen through a camera 300 mm under the screen (600×400 samples, 0.08 mm nominal",
        "pitch, L = 10 mm): **A** 3 % barrel distortion at the corners, 2.5° tilt, cos⁴ vignetting, T(θ) = 1 − 0.3 sin²θ;",
        "**B** 4 % distortion with a k2 of the other sign, principal point 6 px off centre, tangential distortion,",
        "3° tilt about another axis, cos⁴ vignetting, T(θ) = cos^0.6 θ.  Per rig one chessboard frame (11×8 inner",
        "corners, 3.8 mm squares) and one reference bracket (HG 0.5, σt = σs = 0.03 mm⁻¹, single scattering);",
        "then two unknown samples (σt = 0.05, σs = 0.04 mm⁻¹) extracted from **the same frames** with the",
        "calibration and with one nominal pitch and T = 1 (flat field in both).  Shape error |p/p_true·c − 1|",
        "over 5°–55° (c the geometric-mean scale), R, G and B together.  `python -m bench.bench_calibration`.",
        "",
        "| rig | geometry fit (s) | residual rms / max (µm) | mapping vs truth, whole frame, max (µm) | "
        "T(θ) fit (s) | calibrated range | T within 2σ / 1σ of truth | max \\|ΔT\\| |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        m = r["geometry"].mapping
        lines.append(
            f"| {r['name']} | {r['t_geometry']:.2f} | {m.residual_rms_mm * 1e3:.1f} / {m.residual_max_mm * 1e3:.1f} | "
            f"{r['map_err_max'] * 1e3:.1f} | {r['t_screen']:.2f} | {r['T_range'][0]:.1f}–{r['T_range'][1]:.1f}° | "
            f"{100 * r['T_inside2']:.0f} % / "
            f"{100 * r['T_inside1']:.0f} % | {r['T_maxdev']:.4f} |"
        )
    lines += ["", "| rig | sample | calibrated: median / p90 / worst > 40° | nominal pitch, T = 1: median / p90 / "
              "worst > 40° | extraction time calibrated / nominal (s) |", "| --- | --- | --- | --- | --- |"]
    for r in results:
        for spec, res in r["rows"]:
            c, n = res["calibrated"], res["nominal"]
            lines.append(
                f"| {r['name']} | `{spec}` | {100 * c['median']:.2f} % / {100 * c['p90']:.2f} % / "
                f"{100 * c['max40']:.2f} % | {100 * n['median']:.1f} % / {100 * n['p90']:.1f} % / "
                f"{100 * n['max40']:.1f} % | {c['time']:.2f} / {n['time']:.2f} |"
            )
    lines += ["", "![shape error with and without the calibration](../calibration/shape_error.png)", ""]
    OUT_MD.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
