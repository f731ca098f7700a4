"""Dense-media benchmark: the multiple-scattering correction against σt·L, the fixed-point iteration and
the Gauss–Newton fit side by side on the same all-orders frames; the paper's own simulation; the
paper's estimator claim (fine for g ≥ 0.7, failing for g ≤ 0.5) rerun at its density.

Writes ``docs/benchmarks/dense.md`` and ``docs/benchmarks/dense.png``.
Run: ``python -m bench.bench_dense`` (``--quick``: σt·L 0.5 and 2 only, no claim table).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from phasecat.pipelines.extract import ALGORITHM_VERSION, extract_frame_set  # noqa: E402
from phasecat.schemas import ExtractionOptions  # noqa: E402
from phasecat.testing.dense import dense_capture, shape_errors  # noqa: E402

OUT_MD = ROOT / "docs" / "benchmarks" / "dense.md"
OUT_PNG = ROOT / "docs" / "benchmarks" / "dense.png"

TAUS = (0.25, 0.5, 1.0, 2.0, 3.8)
METHODS = (("fixed_point", "fixed-point iteration"), ("fit", "Gauss–Newton fit"))


def _one(cap: Any, *, method: str, estimator: str = "inverse", range_deg: tuple[float, float] = (5.0, 60.0)) -> dict[str, Any]:
    t0 = time.perf_counter()
    try:
        res = extract_frame_set(cap.frames, calibration=cap.calibration, coefficients=cap.coefficients,
                                options=ExtractionOptions(ms_correction="on", channels=["G"], method=estimator,
                                                          ms_method=method))
    except ValueError as exc:
        return {"error": str(exc)[:80], "time": time.perf_counter() - t0}
    dt = time.perf_counter() - t0
    rep = res.diagnostics[0].ms_correction
    err = shape_errors(res, cap, "G", range_deg=range_deg)
    assert rep is not None
    return {**err, "time": dt, "converged": bool(rep.converged), "iterations": rep.iterations,
            "photons": rep.photons, "flags": sorted({f.code for f in res.quality_flags})}


def _cell(r: dict[str, Any]) -> str:
    if "error" in r:
        return f"failed: {r['error']}"
    return (f"{100 * r['median']:.2f} % / {100 * r['p90']:.2f} % · {100 * r['coverage3']:.0f} % · "
            f"{'✓' if r['converged'] else '✗'} {r['iterations']} it · {r['photons'] / 1e6:.1f} M ph · "
            f"{r['time']:.0f} s · θmax {r['theta_max_deg']:.0f}° · min {r['min_measured']:.2g}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    taus = (0.5, 2.0) if args.quick else TAUS
    rows: list[tuple[float, str, dict[str, Any]]] = []
    lines = [
        "## Dense media: multiple-scattering correction (`python -m bench.bench_dense`)",
        "",
        f"Algorithm {ALGORITHM_VERSION}.  All-orders synthetic frames (exact E1 + the OpenCL tracer's E_ms, 4 M "
        "photons, seed 99): HG 0.9, albedo 0.95, L = 50 mm, beam radius 0.5 mm, 800 × 600 samples at 0.25 mm "
        "(a 200 mm × 150 mm screen, corners at θ ≈ 68°), G channel, inverse estimator.  Both methods run on the "
        "same frames, one after the other in one process.  Cells: shape error (|α·p/p_true − 1|, best scale α) "
        "median / 90th percentile over the measured angles from 5° to 60° · share of measured angles with the "
        "truth within 3σ · converged · iterations · photons traced · wall time · last measured angle · "
        "smallest measured value (sr⁻¹).  Wall times are per channel on this shared 2-vCPU machine and vary "
        "with its load by up to 3× between runs; read the two methods side by side.",
        "",
        "| σt·L | " + " | ".join(label for _, label in METHODS) + " |",
        "| ---: | --- | --- |",
    ]
    with tempfile.TemporaryDirectory() as tmp:
        for tau in taus:
            d = Path(tmp) / f"t{tau}"
            d.mkdir()
            cap = dense_capture(d, phase="hg:0.9", tau=tau, albedo=0.95)
            cells = []
            for method, _label in METHODS:
                r = _one(cap, method=method)
                rows.append((tau, method, r))
                cells.append(_cell(r))
                print(tau, method, _cell(r), flush=True)
            lines.append(f"| {tau:g} | " + " | ".join(cells) + " |")
        lines += [
            "",
            "### The paper's own simulation",
            "",
            "L = 200 mm, σt = σs = 0.019 mm⁻¹ (σt·L = 3.8), HG 0.9, 800 × 600 samples at 0.5 mm (a 400 mm × 300 mm "
            "screen); shape error over 5°–50°.",
            "",
            "| method | result |",
            "| --- | --- |",
        ]
        d = Path(tmp) / "paper"
        d.mkdir()
        cap = dense_capture(d, phase="hg:0.9", tau=3.8, albedo=1.0, depth_mm=200.0, pitch_mm=0.5)
        for method, label in METHODS:
            r = _one(cap, method=method, range_deg=(5.0, 50.0))
            print("paper", method, _cell(r), flush=True)
            lines.append(f"| {label} | {_cell(r)} |")
        with _started_from(0.95):
            r = _one(cap, method="fit", range_deg=(5.0, 50.0))
        print("paper, start 0.95", _cell(r), flush=True)
        lines.append(f"| Gauss–Newton fit started from HG 0.95 (not the best all-orders HG) | {_cell(r)} |")
        lines += _range_budget(cap, perturbed=r)
        if not args.quick:
            lines += [
                "",
                "### The paper's claim at its own density",
                "",
                "Same setting (σt·L = 3.8, L = 200 mm), HG g from 0.9 to 0.5; the paper's estimator (Eq. 8, with "
                "the fixed-point correction, the only one it admits) against the inverse estimator with the fit.",
                "",
                "| g | paper estimator + fixed point | inverse + Gauss–Newton fit |",
                "| ---: | --- | --- |",
            ]
            for g in (0.9, 0.7, 0.5):
                d = Path(tmp) / f"claim{g}"
                d.mkdir()
                cap = dense_capture(d, phase=f"hg:{g}", tau=3.8, albedo=1.0, depth_mm=200.0, pitch_mm=0.5)
                a = _one(cap, method="fixed_point", estimator="paper", range_deg=(5.0, 50.0))
                b = _one(cap, method="fit", range_deg=(5.0, 50.0))
                print("claim", g, _cell(a), _cell(b), flush=True)
                lines.append(f"| {g:g} | {_cell(a)} | {_cell(b)} |")
    lines += ["", f"![error and time against σt·L]({OUT_PNG.relative_to(OUT_MD.parent)})", ""]
    OUT_MD.write_text("\n".join(lines) + "\n")
    _plot(rows)
    print(f"wrote {OUT_MD}")
    return 0


@contextlib.contextmanager
def _started_from(g0: float) -> Iterator[None]:
    """The fit started from HG(``g0``) instead of the best all-orders HG (instrumentation: the
    start's influence on the paper setting, where the data determine only the forward angles)."""
    from phasecat.pipelines.extract.ms import fit as ms_fit

    orig = ms_fit.fit_multiple_scattering

    def fit(outcome: Any, **kw: Any) -> Any:
        return orig(ms_fit.parametric_outcome(outcome, g=g0, scale=outcome.raw_scale_norm), **kw)

    ms_fit.fit_multiple_scattering = fit
    try:
        yield
    finally:
        ms_fit.fit_multiple_scattering = orig


def _range_budget(cap: Any, *, perturbed: dict[str, Any]) -> list[str]:
    """Why the measured range ends where it does: per annulus of the converged fit, E1 against the
    noise terms, and over the ±8 % window of the range criterion the single scattering's SNR with
    the data's shot noise alone, with the fit's Monte Carlo noise of E_ms added, and with the model
    error MS_MODEL_REL·E_ms (correlated over the window) added — the criterion itself."""
    import numpy as np

    from phasecat.pipelines.extract.ms import fit as ms_fit

    rec: dict[str, Any] = {}
    orig = ms_fit.determined_bins

    def recording(sel: Any, K: Any, x: Any, model: Any, **kw: Any) -> int:
        rec.update(r=np.asarray(sel.r, float), se=sel.se, e1=K @ x, M=model.M, M_se=model.M_se)
        return orig(sel, K, x, model, **kw)

    ms_fit.determined_bins = recording  # type: ignore[assignment]
    try:
        _one(cap, method="fit", range_deg=(5.0, 50.0))
    finally:
        ms_fit.determined_bins = orig  # type: ignore[assignment]
    if not rec:
        return []
    L = float(cap.calibration.depth_mm)
    r = rec["r"]
    th = np.degrees(np.arctan(r / L))
    out = [
        "",
        "Why the measured range ends near 15° here: per radial bin (0.5 mm) of the converged fit, the single "
        "scattering E1 against E_ms, the data's noise σ_d and the fit's Monte Carlo noise σ_MC of E_ms; then "
        "the SNR of E1 summed over the criterion's window (±8 % of r) with σ_d alone (a perfect model of E_ms), "
        f"with σ_MC added, and with the model error {ms_fit.MS_MODEL_REL:g}·E_ms added (correlated over the "
        f"window: the criterion, which needs {ms_fit.MIN_SS_SNR:g}).",
        "",
        "| θ | E1 / E_ms | E1 / σ_d (bin) | E1 / σ_MC (bin) | SNR, σ_d | SNR, σ_d + σ_MC | SNR, + model error |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    snr = np.zeros((r.size, 3))
    for i in range(r.size):
        w = np.abs(r - r[i]) <= 0.08 * r[i]
        s1 = float(np.sum(rec["e1"][w]))
        d = float(np.sqrt(np.sum(rec["se"][w] ** 2)))
        mc = float(np.sqrt(np.sum(rec["M_se"][w] ** 2)))
        model = ms_fit.MS_MODEL_REL * float(np.sum(rec["M"][w]))
        snr[i] = (s1 / d, s1 / np.hypot(d, mc), s1 / (np.hypot(d, mc) + model))
    for a in (10, 15, 20, 25, 30, 35, 40, 45, 50):
        if a > th[-1] + 0.5:
            break
        i = int(np.argmin(np.abs(th - a)))
        out.append(f"| {a}° | {100 * rec['e1'][i] / rec['M'][i]:.2g} % | {rec['e1'][i] / rec['se'][i]:.2g} | "
                   f"{rec['e1'][i] / rec['M_se'][i]:.2g} | {snr[i, 0]:.3g} | {snr[i, 1]:.3g} | {snr[i, 2]:.3g} |")

    def reach(k: int) -> float:
        below = np.nonzero(snr[:, k] < ms_fit.MIN_SS_SNR)[0]
        return float(th[below[0]]) if below.size else float(th[-1])

    out += [
        "",
        f"The single scattering stays above {ms_fit.MIN_SS_SNR:g}× the noise to {reach(0):.0f}° with the shot "
        f"noise alone, to {reach(1):.0f}° with the fit's Monte Carlo noise of E_ms added, and to {reach(2):.0f}° "
        f"with a {100 * ms_fit.MS_MODEL_REL:g} % model error of E_ms.  At this density E1 is "
        f"{100 * rec['e1'][-1] / rec['M'][-1]:.2g} % of E_ms at the frame's last annulus "
        f"({th[-1]:.0f}°): a measured range to 50° would need E_ms known to a fraction of that and, even then, "
        f"about {max(1.0, (ms_fit.MIN_SS_SNR / max(snr[-1, 0], 1e-9)) ** 2):.0f}× the light per annulus there.  "
        "More photons in the fit alone cannot do it: its Monte Carlo noise is already of the order of the model "
        "error.  So the range ends where the model's accuracy, not the fit, says; beyond it the curve is the "
        "fill (not `measured`, σ of the fill).  The row started from HG 0.95 shows what the fill rests on: "
        + ("the fit does not converge from there and says so (`ms_not_converged`, widened σ)."
           if not perturbed.get("converged", True) else "from there it converges to the same curve."),
    ]
    return out


def _plot(rows: list[tuple[float, str, dict[str, Any]]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for method, label in METHODS:
        pts = [(t, r) for t, m, r in rows if m == method and "error" not in r]
        if not pts:
            continue
        t = [p[0] for p in pts]
        a1.plot(t, [100 * max(p[1]["median"], 1e-3) for p in pts], "o-", label=f"{label}, median")
        a1.plot(t, [100 * max(p[1]["p90"], 1e-3) for p in pts], "s--", label=f"{label}, 90th pct")
        for tt, p in pts:
            if not p["converged"]:
                a1.plot([tt], [100 * max(p["p90"], 1e-3)], "kx", ms=10)
        a2.plot(t, [p[1]["time"] for p in pts], "o-", label=label)
    a1.set_xlabel("σt·L")
    a1.set_ylabel("shape error over 5°–60° (%)")
    a1.set_yscale("log")
    a1.axhline(3, color="0.6", lw=0.8)
    a1.axhline(8, color="0.6", lw=0.8, ls="--")
    a1.legend(fontsize=7)
    a1.set_title("× = not converged")
    a2.set_xlabel("σt·L")
    a2.set_ylabel("wall time per channel (s)")
    a2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(OUT_PNG, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
