"""The campaign report: ``DIR/report.json`` (a :class:`~phasecat.schemas.campaign.CampaignReport`) and
``DIR/index.html``, a single page that opens from disk with no server (plots inline as base64 PNG).

:func:`medium_report` turns one medium's per-rig tables and the consistency check of
:mod:`phasecat.pipelines.campaign` into a :class:`~phasecat.schemas.campaign.MediumReport`;
:func:`write_report` writes both files.
"""

from __future__ import annotations

import base64
import html
import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..schemas import CHANNELS, Channel, PhaseFunctionTable, RigCalibration
from ..schemas.campaign import (
    CampaignReport,
    ChannelConsistency,
    CombinedReport,
    MeasurementConditions,
    MediumReport,
    RigReport,
    RigSummary,
)
from .campaign import ConsistencyResult, RigGeometry, check_consistency
from .plotting import Curve, draw_phase_functions


def medium_report(
    slug: str,
    curves: Mapping[str, Mapping[Any, PhaseFunctionTable]],
    *,
    name: str | None = None,
    conditions: MeasurementConditions | None = None,
    threshold: float = 2.0,
    min_rigs: int = 3,
    frame_sets: Mapping[str, Sequence[str]] | None = None,
    versions: Mapping[str, Mapping[Channel, int]] | None = None,
    geometry: Mapping[str, RigGeometry] | None = None,
) -> tuple[MediumReport, ConsistencyResult]:
    """Check and combine one medium's rigs (rig id → channel → table) into its report section;
    ``geometry`` (rig id → stated depth, σt per channel) completes the diagnosis of a flagged rig."""
    result = check_consistency(curves, threshold=threshold, min_rigs=min_rigs, geometry=geometry)
    rigs = []
    for rig, verdict in result.verdicts.items():
        tables = [curves[rig][c] for c in sorted(curves[rig], key=lambda c: CHANNELS.index(Channel(c).value))]
        rigs.append(RigReport(
            rig=rig,
            chi2_per_dof=verdict.chi2_per_dof,
            dof=verdict.dof,
            flagged=verdict.flagged,
            reason=verdict.reason,
            angle_scale=verdict.angle_scale,
            chi2_per_dof_rescaled=verdict.chi2_per_dof_rescaled,
            depth_error=verdict.depth_error,
            depth_error_sigma=_finite(verdict.depth_error_sigma),
            pitch_error=verdict.pitch_error,
            pitch_error_sigma=_finite(verdict.pitch_error_sigma),
            used_in_combination=verdict.used_in_combination,
            channels=[ChannelConsistency(channel=ch, chi2=c.chi2, dof=c.dof, chi2_per_dof=c.per_dof,
                                         theta_range=c.theta_range) for ch, c in verdict.channels.items()],
            curves=tables,
            frame_sets=list((frame_sets or {}).get(rig, [])),
            catalogue_versions=dict((versions or {}).get(rig, {})),
        ))
    combined = CombinedReport(
        rigs=[r for r, v in result.verdicts.items() if v.used_in_combination],
        channels=[result.combined[c].table for c in sorted(result.combined, key=lambda c: CHANNELS.index(c.value))],
    )
    report = MediumReport(slug=slug, name=name, conditions=conditions or MeasurementConditions(), rigs=rigs,
                          combined=combined, notes=list(result.notes))
    return report, result


def _depth_cell(r: RigReport) -> str:
    """A flagged rig's depth error and its σ in percent, else a dash."""
    if r.depth_error is None:
        return "—"
    sigma = "" if r.depth_error_sigma is None else f" ± {100 * r.depth_error_sigma:.1f}"
    return f"{100 * r.depth_error:+.1f}{sigma} %"


def _finite(x: float | None) -> float | None:
    return x if x is not None and math.isfinite(x) else None


# ---------------------------------------------------------------- html


def _figure_uri(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def ratio_figure(medium: MediumReport, channel: Channel) -> Any:
    """Each rig's curve divided by the combination over the common range (log θ), with its ±2σ band;
    a matplotlib ``Figure``, the legend outside the data."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import FormatStrFormatter, LogLocator, NullFormatter

    assert medium.combined is not None
    comb = next(t for t in medium.combined.channels if t.channel == channel)
    th = comb.theta_array()
    cv = comb.values_array()
    common = np.asarray(comb.measured, bool)
    fig = Figure(figsize=(7.4, 3.2), layout="constrained")
    ax = fig.add_subplot()
    for i, rig in enumerate(medium.rigs):
        table = next((t for t in rig.curves if t.channel == channel), None)
        if table is None:
            continue
        v = np.interp(th, table.theta_array(), table.values_array())
        s = np.interp(th, table.theta_array(), np.asarray(table.sigma or [0.0] * len(table.theta)))
        r = np.where(common, v / np.maximum(cv, 1e-300), np.nan)
        band = np.where(common, 2 * s / np.maximum(cv, 1e-300), np.nan)
        deg = np.degrees(th)
        style = "-." if rig.flagged else "-"
        ax.plot(deg, r, style, color=f"C{i}", lw=1.4, label=f"{rig.rig}{' (flagged)' if rig.flagged else ''}")
        ax.fill_between(deg, r - band, r + band, color=f"C{i}", alpha=0.15, lw=0)
    ax.axhline(1.0, color="k", lw=0.8)
    lo, hi = np.degrees(th[common][[0, -1]])
    ax.set_xlim(lo, hi)
    ax.set_xscale("log")
    ax.xaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))  # 1°, 2°, 5°, 10°, 20°, 50°
    ax.xaxis.set_major_formatter(FormatStrFormatter("%g°"))
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("θ (degrees, common measured range, log scale)")
    ax.set_ylabel("p_rig / p_combined")
    ax.grid(True, which="both", alpha=0.3)
    # outside the data, as every phase-function figure (pipelines.plotting)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, frameon=False)
    ax.set_title(f"{medium.slug} {channel.value}: each rig against the combination (±2σ)", fontsize=9)
    return fig


def curves_figure(medium: MediumReport, channel: Channel, truth: Any | None = None) -> Any:
    """Every rig's curve (a flagged one dash-dotted), the combination and the truth (dotted) of one
    channel, drawn by :func:`~phasecat.pipelines.plotting.draw_phase_functions`: a matplotlib ``Figure``."""
    from .plotting import new_figure

    assert medium.combined is not None
    curves = []
    for rig in medium.rigs:
        table = next((t for t in rig.curves if t.channel == channel), None)
        if table is not None:
            curves.append(Curve(f"{rig.rig}{' (flagged)' if rig.flagged else ''}", table.theta_array(),
                                table.values_array(), sigma=np.asarray(table.sigma) if table.sigma else None,
                                measured=np.asarray(table.measured) if table.measured else None,
                                style="-." if rig.flagged else "-"))
    comb = next(t for t in medium.combined.channels if t.channel == channel)
    curves.append(Curve("combined", comb.theta_array(), comb.values_array(), sigma=np.asarray(comb.sigma),
                        measured=np.asarray(comb.measured), style="-"))
    if truth is not None:
        from .phase import phase_grid

        theta = phase_grid(g=min(max(float(truth.mean_cosine()), 0.0), 0.99), n=721)
        curves.append(Curve("truth", theta, truth.pdf(theta), style=":", reference=True))
    fig = new_figure(True)
    draw_phase_functions(fig, curves, title=f"{medium.name or medium.slug} — channel {channel.value}")
    return fig


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "—" if x is None or not math.isfinite(x) else format(x, spec)


_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1320px; color: #222; }
table { border-collapse: collapse; margin: 0.6em 0 1.2em; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.6em; text-align: left; vertical-align: top; }
th { background: #f3f3f3; }
tr.flagged td { background: #fde8e8; }
.ok { color: #1a7f37; font-weight: 600; } .bad { color: #b42318; font-weight: 600; }
img { max-width: 100%; } .plots { display: flex; flex-wrap: wrap; gap: 1em; }
figure.channel-plots { margin: 0; padding: 0.4em; background: #fff; }
.note { color: #555; font-size: 0.9em; }
"""


def rig_summary(calibration: RigCalibration) -> RigSummary:
    """A rig's calibration as the report shows it: geometry, mapping residual, screen response T(θ)."""
    mapping = calibration.mapping
    return RigSummary(
        rig=calibration.rig_id, depth_mm=calibration.depth_mm,
        pixel_pitch_mm=mapping.pitch_center_mm if mapping is not None else calibration.pixel_pitch_mm,
        mapping_model=mapping.model if mapping is not None else None,
        mapping_residual_rms_mm=mapping.residual_rms_mm if mapping is not None else None,
        mapping_residual_max_mm=mapping.residual_max_mm if mapping is not None else None,
        screen_response=calibration.screen_response,
    )


def _response_png(rigs: Sequence[RigSummary]) -> str:
    """T(θ) ± 1σ of every rig that has one, the calibrated range solid, as an inline PNG."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 3.4), dpi=100, layout="constrained")
    ax = fig.add_subplot()
    for r in rigs:
        t = r.screen_response
        if t is None:
            continue
        deg = np.degrees(np.asarray(t.theta, float))
        v, s = np.asarray(t.values, float), np.asarray(t.sigma, float)
        inside = (deg >= np.degrees(t.theta_min)) & (deg <= np.degrees(t.theta_max))
        (line,) = ax.plot(deg[inside], v[inside], label=f"{r.rig} (calibrated {np.degrees(t.theta_min):.0f}–"
                                                        f"{np.degrees(t.theta_max):.0f}°)")
        ax.plot(deg, v, ":", color=line.get_color())
        ax.fill_between(deg, v - s, v + s, color=line.get_color(), alpha=0.25, linewidth=0)
    ax.set_xlabel("incidence angle θ (°)")
    ax.set_ylabel("screen response T(θ)")
    ax.set_title("diffuser response per rig (±1σ band; dotted: extrapolated)", fontsize=9)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, frameon=False)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _rigs_html(rigs: Sequence[RigSummary]) -> list[str]:
    e = html.escape
    parts = ["<h2 id='rigs'>Rigs</h2>", "<table><tr><th>rig</th><th>depth L (mm)</th><th>pixel pitch (mm)</th>"
             "<th>camera-to-screen mapping</th><th>residual rms / max (µm)</th><th>screen response T(θ)</th></tr>"]
    for r in rigs:
        mapping = e(r.mapping_model) if r.mapping_model else "nominal pitch (uncalibrated)"
        resid = (f"{1000 * r.mapping_residual_rms_mm:.1f} / {1000 * (r.mapping_residual_max_mm or 0):.1f}"
                 if r.mapping_residual_rms_mm is not None else "—")
        t = r.screen_response
        resp = (f"{e(t.model)}, {np.degrees(t.theta_min):.0f}–{np.degrees(t.theta_max):.0f}°"
                + (f", reference {e(t.reference.phase)}" if t.reference is not None else "")
                if t is not None else "none (T = 1 assumed)")
        parts.append(f"<tr><td>{e(r.rig)}</td><td>{r.depth_mm:g}</td><td>{r.pixel_pitch_mm:.5g}</td>"
                     f"<td>{mapping}</td><td>{resid}</td><td>{resp}</td></tr>")
    parts.append("</table>")
    if any(r.screen_response is not None for r in rigs):
        parts.append(f"<img alt='screen response per rig' src='{_response_png(rigs)}'>")
    return parts


def render_html(report: CampaignReport, *, truth: Mapping[str, Mapping[str, Any]] | None = None,
                errors: Mapping[str, Mapping[str, Mapping[str, float]]] | None = None) -> str:
    """The report as one self-contained HTML page.

    ``truth``: slug → channel → PhaseModel drawn dotted (synthetic campaigns); ``errors``: slug →
    channel → {label: relative rms error} shown as a table.
    """
    e = html.escape
    parts = [f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>Campaign {e(report.campaign)}"
             f"</title><style>{_CSS}</style></head><body>",
             f"<h1>Campaign <code>{e(report.campaign)}</code></h1>",
             f"<p class='note'>Channels {', '.join(c.value for c in report.channels)}. p(θ) in sr⁻¹ with ∫p dω = 1. "
             f"Each rig is compared with the inverse-variance combination of the others over their common measured "
             f"range; χ²/dof above {report.chi2_threshold:g} flags it and removes it from the combination. "
             f"Machine-readable: <a href='report.json'>report.json</a>.</p>"]
    parts += [f"<p class='note'>{e(n)}</p>" for n in report.notes]
    if report.rigs:
        parts += _rigs_html(report.rigs)
    parts.append("<ul>" + "".join(f"<li><a href='#{e(m.slug)}'>{e(m.name or m.slug)}</a>"
                                  f"{' — <span class=bad>flagged: ' + e(', '.join(r.rig for r in m.rigs if r.flagged)) + '</span>' if any(r.flagged for r in m.rigs) else ''}"
                                  f"</li>" for m in report.media) + "</ul>")
    for m in report.media:
        parts.append(f"<h2 id='{e(m.slug)}'>{e(m.name or m.slug)} <code>{e(m.slug)}</code></h2>")
        cond = m.conditions.model_dump(exclude_none=True)
        if cond:
            parts.append("<p>" + "; ".join(f"<b>{e(k)}</b>: {e(str(v))}" for k, v in cond.items()) + "</p>")
        parts += [f"<p class='note'>{e(n)}</p>" for n in m.notes]
        parts.append("<table><tr><th>rig</th><th>χ²/dof</th><th>angles</th><th>per channel</th>"
                     "<th>depth error (1σ)</th><th>verdict</th><th>reason</th></tr>")
        for r in m.rigs:
            per = ", ".join(f"{c.channel.value} {_fmt(c.chi2_per_dof)}" for c in r.channels)
            verdict = "<span class=bad>flagged</span>" if r.flagged else "<span class=ok>consistent</span>"
            parts.append(f"<tr class='{'flagged' if r.flagged else ''}'><td>{e(r.rig)}</td>"
                         f"<td>{_fmt(r.chi2_per_dof)}</td><td>{r.dof}</td><td>{e(per)}</td>"
                         f"<td>{_depth_cell(r)}</td><td>{verdict}</td><td>{e(r.reason)}</td></tr>")
        parts.append("</table>")
        if m.combined is not None:
            parts.append("<table><tr><th>channel</th><th>combined from</th><th>measured (°, union)</th>"
                         "<th>g</th><th>median σ/p in range</th><th>rig scales</th><th>Birge ratio</th></tr>")
            for t in m.combined.channels:
                meas = np.asarray(t.measured, bool)
                th = np.degrees(t.theta_array()[meas])
                rel = np.asarray(t.sigma)[meas] / np.maximum(t.values_array()[meas], 1e-300)
                par = t.provenance.parameters if t.provenance is not None else {}
                scales = ", ".join(f"{k} {v:.3f}" for k, v in (par.get("rig_scales") or {}).items())
                parts.append(f"<tr><td>{t.channel.value}</td><td>{e(', '.join(m.combined.rigs))}</td>"
                             f"<td>{th[0]:.2f}–{th[-1]:.2f}</td><td>{t.g:.4f}</td>"
                             f"<td>{100 * float(np.median(rel)):.1f} %</td><td>{e(scales) or '—'}</td>"
                             f"<td>{_fmt(par.get('birge_ratio'), '.2f')}</td></tr>")
            parts.append("</table>")
            if errors and m.slug in errors:
                labels = sorted({k for ch in errors[m.slug].values() for k in ch})
                parts.append("<table><tr><th>channel</th>" + "".join(f"<th>{e(k)}</th>" for k in labels) + "</tr>")
                for ch, row in errors[m.slug].items():
                    parts.append(f"<tr><td>{e(ch)}</td>" + "".join(
                        f"<td>{_fmt(100 * row[k], '.1f') + ' %' if k in row else '—'}</td>" for k in labels) + "</tr>")
                parts.append("</table><p class='note'>relative rms error against the truth over the measured "
                             "range.</p>")
            parts.append(f"<div class='plots' id='plots-{e(m.slug)}'>")
            for t in m.combined.channels:
                model = (truth or {}).get(m.slug, {}).get(t.channel.value)
                # one block per channel (an anchor to link to, and to take a screenshot of)
                parts.append(f"<figure class='channel-plots' id='plots-{e(m.slug)}-{t.channel.value}'>")
                parts.append(f"<img alt='{e(m.slug)} {t.channel.value} curves' "
                             f"src='{_figure_uri(curves_figure(m, t.channel, model))}'>")
                parts.append(f"<img alt='{e(m.slug)} {t.channel.value} ratios' "
                             f"src='{_figure_uri(ratio_figure(m, t.channel))}'>")
                parts.append("</figure>")
            parts.append("</div>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(report: CampaignReport, out: str | Path, *, truth: Mapping[str, Mapping[str, Any]] | None = None,
                 errors: Mapping[str, Mapping[str, Mapping[str, float]]] | None = None) -> tuple[Path, Path]:
    """Write ``out/report.json`` and ``out/index.html``; return their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    json_path = out / "report.json"
    json_path.write_text(report.model_dump_json(indent=1), encoding="utf-8")
    html_path = out / "index.html"
    html_path.write_text(render_html(report, truth=truth, errors=errors), encoding="utf-8")
    return html_path, json_path


__all__ = ["medium_report", "render_html", "rig_summary", "write_report"]
