"""A medium for other renderers: per-channel phase functions and σt, σs in one file.

:func:`renderer_export` gathers what a renderer needs of a measured liquid — per channel R, G, B its
phase function and σt, σs both as measured (on the diluted sample) and at the liquid's own
concentration (× the dilution factor D; coefficients are linear in the number of particles, the phase
function does not change) — into one document, written as

* JSON (:func:`export_json`): the document itself;
* CSV (:func:`export_csv`): ``theta_deg, p_R, p_G, p_B`` under a header of ``#`` lines with σt, σs;
* a Mitsuba 3 scene file (:func:`export_mitsuba_xml`) and the same media as dicts for
  ``mitsuba.load_dict`` (:func:`mitsuba_media`): one ``homogeneous`` medium per channel.

Why one medium per channel: a Mitsuba 3 phase function may weight channels differently, but its
stock tabulated one, ``tabphase``, holds a single table for every wavelength (as ``hg`` holds a single
g), and an RGB or spectral path shares one sampled direction across its channels.  The exact and
portable way to give each channel its own p(θ) is one render per channel — the channel's medium (grey
σt and albedo, the channel's table) in an otherwise unchanged scene — keeping that channel of each
render: what the previews do (:mod:`.media`).  Media whose channels share one table may instead use
one medium with RGB σt, albedo (the export says when the tables agree).

The phase functions are given on one θ grid, the union of the channels' own samples: each channel's
values at its own angles are its stored samples, and at the other channels' angles they are the
values of the same log-linear interpolant (:class:`phasecat.pipelines.phase.TabulatedPhase`), so the
union table stands for the same continuous function.  p is in sr⁻¹ with ∫ p dω = 1.  The Mitsuba
media tabulate it on a regular cos θ grid (:func:`tabulate_phase`); a forward peak too narrow for the
finest grid is cut and its fraction f sent on unscattered (σs′ = σs(1 − f), σt′ = σt − σs f), which
the file states.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from phasecat.pipelines.phase import CHANNELS, TabulatedPhase, coerce_phase

from .tabphase import _tabphase_string, tabulate_phase

#: ``format`` of the document (readers check it)
EXPORT_FORMAT = "phasecat-renderer-export"
EXPORT_VERSION = 1
NORMALISATION = "p in sr^-1, integral over the sphere = 1 (paper convention: 4*pi*p)"


def _theta_union(models: Mapping[str, Any]) -> np.ndarray:
    """The union of the channels' own θ samples (radians); a 1° grid for models without samples."""
    parts = [np.asarray(m.theta, dtype=np.float64) for m in models.values() if hasattr(m, "theta")]
    if not parts:
        parts = [np.radians(np.linspace(0.0, 180.0, 181))]
    th = np.unique(np.concatenate(parts))
    return th[(th >= 0.0) & (th <= math.pi)]


def _model(phase: Any, name: str) -> Any:
    table = getattr(phase, "theta_array", None)
    if table is not None:  # a schemas.PhaseFunctionTable: the interpolant the catalogue stands for
        return TabulatedPhase(phase.theta_array(), phase.values_array())
    return coerce_phase(phase, name, name=f"channels[{name!r}]")


def _coefficient(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} = {value!r} must be a finite number ≥ 0 (mm⁻¹)")
    return float(value)


def renderer_export(
    channels: Mapping[Any, tuple[Any, float, float]],
    *,
    dilution: float | None,
    medium: str,
    versions: Mapping[Any, int] | None = None,
    notes: list[str] | None = None,
) -> dict[str, Any]:
    """The export document of a medium.

    ``channels``: R, G, B → (phase, σt, σs as measured, mm⁻¹); phase a ``schemas.PhaseFunctionTable``, a
    model of :mod:`phasecat.pipelines.phase` or a mapping with ``theta``/``values``.  ``dilution``: the
    measured sample's dilution factor D ≥ 1 (None: not stated, the liquid is taken as measured, D = 1).
    """
    by_name = {str(getattr(k, "value", k)): v for k, v in channels.items()}
    missing = [c for c in CHANNELS if c not in by_name]
    if missing:
        raise ValueError(f"channels: {missing} are missing; a renderer export needs R, G and B")
    if dilution is not None and (isinstance(dilution, bool) or not math.isfinite(dilution) or dilution < 1.0):
        raise ValueError(f"dilution = {dilution!r} must be a factor ≥ 1 (400: one part in 400)")
    d = 1.0 if dilution is None else float(dilution)
    models = {c: _model(by_name[c][0], c) for c in CHANNELS}
    theta = _theta_union(models)
    coeff: dict[str, dict[str, float]] = {}
    for c in CHANNELS:
        st = _coefficient(f"channels[{c!r}].sigma_t", by_name[c][1])
        ss = _coefficient(f"channels[{c!r}].sigma_s", by_name[c][2])
        if ss > st * (1 + 1e-12):
            raise ValueError(f"channels[{c!r}]: sigma_s = {ss!r} exceeds sigma_t = {st!r} (albedo > 1)")
        coeff[c] = {"sigma_t_measured": st, "sigma_s_measured": ss, "sigma_t": st * d, "sigma_s": ss * d,
                    "albedo": ss / st if st > 0 else 0.0, "g": float(models[c].mean_cosine())}
    p = {c: [float(f"{v:.10g}") for v in np.asarray(models[c].pdf(theta), dtype=np.float64)] for c in CHANNELS}
    same = all(p[c] == p[CHANNELS[0]] for c in CHANNELS)
    return {
        "format": EXPORT_FORMAT, "format_version": EXPORT_VERSION, "medium": medium,
        "versions": {str(getattr(k, "value", k)): int(v) for k, v in (versions or {}).items()},
        "dilution": d, "dilution_stated": dilution is not None,
        "concentration_note": f"sigma_t, sigma_s: the liquid at its own concentration = {d:g} x the measured "
                              f"(diluted 1:{d:g}) sample's sigma_t_measured, sigma_s_measured",
        "units": {"sigma": "mm^-1", "theta": "degrees", "p": NORMALISATION},
        "channels": coeff, "same_phase_function": same,
        "theta_deg": [float(f"{v:.10g}") for v in np.degrees(theta)], "p": p,
        "notes": list(notes or []),
    }


def _check(doc: Mapping[str, Any]) -> None:
    if doc.get("format") != EXPORT_FORMAT:
        raise ValueError(f"format = {doc.get('format')!r} is not a {EXPORT_FORMAT} document")


def export_json(doc: Mapping[str, Any]) -> bytes:
    _check(doc)
    return (json.dumps(doc, indent=1, ensure_ascii=False) + "\n").encode("utf-8")


def read_export_json(data: bytes) -> dict[str, Any]:
    doc = json.loads(data.decode("utf-8"))
    _check(doc)
    return dict(doc)


def export_csv(doc: Mapping[str, Any]) -> bytes:
    """``theta_deg, p_R, p_G, p_B`` under ``#`` lines: medium, versions, dilution, σt, σs per channel."""
    _check(doc)
    buf = io.StringIO()
    vs = " ".join(f"{k}=v{v}" for k, v in doc["versions"].items())
    buf.write(f"# phasecat renderer export: medium={doc['medium']} {vs}\n")
    buf.write(f"# {doc['units']['p']}; theta in degrees; sigma in mm^-1\n")
    buf.write(f"# dilution={doc['dilution']:g} ({'stated by the measurement' if doc['dilution_stated'] else 'none stated'}); "
              f"{doc['concentration_note']}\n")
    for key in ("sigma_t", "sigma_s", "sigma_t_measured", "sigma_s_measured", "g"):
        buf.write(f"# {key}: " + ", ".join(f"{c}={doc['channels'][c][key]:.8g}" for c in CHANNELS) + "\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["theta_deg", *[f"p_{c}" for c in CHANNELS]])
    for i, th in enumerate(doc["theta_deg"]):
        w.writerow([repr(th), *[repr(doc["p"][c][i]) for c in CHANNELS]])
    return buf.getvalue().encode("utf-8")


def read_export_csv(data: bytes) -> dict[str, Any]:
    """The CSV back: ``theta_deg`` and ``p`` per channel as arrays, the header's numbers per key and channel."""
    text = data.decode("utf-8").splitlines()
    header: dict[str, dict[str, float]] = {}
    for line in text:
        if line.startswith("# ") and ": " in line and "=" in line.split(": ", 1)[1]:
            key, rest = line[2:].split(": ", 1)
            try:
                header[key] = {k: float(v) for k, v in (kv.split("=") for kv in rest.split(", "))}
            except ValueError:
                continue
    rows = list(csv.DictReader([ln for ln in text if ln and not ln.startswith("#")]))
    return {"theta_deg": np.array([float(r["theta_deg"]) for r in rows]),
            "p": {c: np.array([float(r[f"p_{c}"]) for r in rows]) for c in CHANNELS}, "header": header}


def _mitsuba_channel(doc: Mapping[str, Any], c: str, tolerance: float) -> dict[str, Any]:
    """Channel ``c``'s tabphase table and its coefficients after any peak cut (mm⁻¹, the liquid's own)."""
    tab = tabulate_phase(TabulatedPhase(np.radians(doc["theta_deg"]), doc["p"][c]), tolerance=tolerance)
    f = tab.truncated_fraction
    st, ss = doc["channels"][c]["sigma_t"], doc["channels"][c]["sigma_s"]
    st2, ss2 = st - ss * f, ss * (1.0 - f)
    return {"values": _tabphase_string(tab.values), "sigma_t": st2, "albedo": ss2 / st2 if st2 > 0 else 0.0,
            "points": tab.n, "truncated_fraction": f, "g_table": tab.g_table, "transport_error": tab.transport_error}


def mitsuba_media(doc: Mapping[str, Any], *, unit_mm: float = 1.0, tolerance: float = 1e-3) -> dict[str, dict[str, Any]]:
    """Channel → a Mitsuba 3 ``homogeneous`` medium dict (for ``mitsuba.load_dict``, as a shape's
    ``interior``); render once per channel with its medium and keep that channel (see the module).

    ``unit_mm``: millimetres per scene unit (1: a scene in mm; 1000: in metres) — the coefficients are
    per scene unit.  ``tolerance``: of σs(1 − g) through the tabphase grid (:func:`tabulate_phase`).
    """
    _check(doc)
    out = {}
    for c in CHANNELS:
        m = _mitsuba_channel(doc, c, tolerance)
        out[c] = {"type": "homogeneous", "sigma_t": float(m["sigma_t"]), "albedo": float(m["albedo"]),
                  "scale": float(unit_mm), "phase": {"type": "tabphase", "values": m["values"]}}
    return out


def export_mitsuba_xml(doc: Mapping[str, Any], *, unit_mm: float = 1.0, tolerance: float = 1e-3) -> bytes:
    """A Mitsuba 3 scene file holding one medium per channel, ids ``<medium>_R``, ``_G``, ``_B``.

    ``<include filename="…"/>`` it into a scene (or paste the media) and reference a channel's medium as a
    shape's interior; render once per channel and keep that channel of each image (see the module).
    """
    _check(doc)
    ident = "".join(ch if ch.isalnum() else "_" for ch in doc["medium"])
    lines = [
        '<?xml version="1.0" encoding="utf-8"?>',
        f"<!-- phasecat renderer export of {doc['medium']} "
        + " ".join(f"{k} v{v}" for k, v in doc["versions"].items()) + " -->",
        f"<!-- sigma_t, albedo at the liquid's own concentration: {doc['dilution']:g} x the measured sample "
        f"(dilution {doc['dilution']:g}{'' if doc['dilution_stated'] else ', none stated'}); per scene unit, "
        f"scale = {unit_mm:g} mm per unit -->",
        "<!-- tabphase holds one table for all wavelengths: render once per channel with that channel's "
        "medium and keep that channel of the image -->",
        '<scene version="3.0.0">',
    ]
    for c in CHANNELS:
        m = _mitsuba_channel(doc, c, tolerance)
        ch = doc["channels"][c]
        cut = (f"forward peak cut: {m['truncated_fraction']:.4g} of scattering sent on unscattered, "
               f"sigma_t and albedo adjusted" if m["truncated_fraction"] > 0 else "no peak cut")
        lines += [
            f"    <!-- channel {c}: g = {ch['g']:.6g}, measured sigma_t = {ch['sigma_t_measured']:.6g}, "
            f"sigma_s = {ch['sigma_s_measured']:.6g} mm^-1; liquid sigma_t = {ch['sigma_t']:.6g}, sigma_s = "
            f"{ch['sigma_s']:.6g} mm^-1; tabphase of {m['points']} points on cos(theta) from -1 to +1, "
            f"relative error of sigma_s(1 - g) {m['transport_error']:.2g}; {cut} -->",
            f'    <medium type="homogeneous" id="{ident}_{c}">',
            f'        <float name="sigma_t" value="{m["sigma_t"]:.9g}"/>',
            f'        <float name="albedo" value="{m["albedo"]:.9g}"/>',
            f'        <float name="scale" value="{unit_mm:.9g}"/>',
            '        <phase type="tabphase">',
            f'            <string name="values" value="{m["values"]}"/>',
            "        </phase>",
            "    </medium>",
        ]
    lines.append("</scene>")
    return ("\n".join(lines) + "\n").encode("utf-8")
