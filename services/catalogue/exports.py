"""Exports of a catalogue version: JSON, CSV, NPZ, Mitsuba 3 ``tabphase``, MCX ``invcdf``.

Every export is normalised to ∫ p dω = 1 (sr⁻¹; the paper's 4π convention is
p_paper = 4π · p) and says so in its header.  JSON, CSV and NPZ carry the
stored samples exactly.  The Mitsuba and MCX exports resample the continuous
function the samples stand for — ``phasecat.pipelines.phase.TabulatedPhase``,
log-linear in μ = cosθ between samples, which keeps forward peaks accurate on
refined grids — onto a regular μ grid (Mitsuba, which then interpolates
linearly) or into an exact inverse CDF (MCX).  The Mitsuba grid is chosen by
``phasecat.pipelines.render.tabulate_phase``, the function the render worker's
previews use: the coarsest regular grid that keeps σs(1 − g) within a tolerance,
with a forward peak too narrow for the finest grid cut flat and its mass
reported (the header says the grid size, the accuracy and that fraction).  Each export has a reader here;
the tests read every one back.

A whole medium — the three channels of one version reference with σt, σs as measured and at the
liquid's own concentration — is exported for renderers by :func:`render_medium`
(``phasecat.pipelines.render.export``): a Mitsuba 3 scene file with one medium per channel, JSON, or a
CSV of θ and p per channel.
"""

from __future__ import annotations

import csv
import io
import json
import math
import threading
from collections import OrderedDict
from typing import Any
from xml.etree import ElementTree

import numpy as np

from phasecat.pipelines.phase import TabulatedPhase
from phasecat.pipelines.render import Tabulation, tabulate_phase
from phasecat.pipelines.render import export as renderer
from phasecat.schemas import Channel, ChannelCoefficients
from phasecat.schemas.catalogue import MediumPhaseFunctions, MediumPublic, PhaseFunctionVersionPublic

FORMATS: dict[str, tuple[str, str]] = {
    # format → (media type, file extension)
    "json": ("application/json", "json"),
    "csv": ("text/csv; charset=utf-8", "csv"),
    "npz": ("application/octet-stream", "npz"),
    "mitsuba": ("application/xml", "xml"),
    "mcx": ("application/json", "mcx.json"),
}

#: Relative accuracy of σs(1 − g) through the Mitsuba table when no grid size is asked for
#: (the previews' tolerance).
MITSUBA_TOLERANCE = 1e-3
#: Default number of inverse-CDF nodes of the MCX export.
MCX_DEFAULT_N = 4097
MAX_N = 200_001

NORMALISATION_NOTE = (
    "p in sr^-1 normalised so that the integral over the sphere is 1 (paper convention: 4*pi*p)"
)


def export_name(version: PhaseFunctionVersionPublic, fmt: str) -> str:
    """File name of an export, e.g. ``milk_R_v3.csv`` (slug and channel cannot hold path characters)."""
    return f"{version.medium}_{version.channel.value}_v{version.version}.{FORMATS[fmt][1]}"


# ---------------------------------------------------------------- numerics

_phases: OrderedDict[str, TabulatedPhase] = OrderedDict()
_phases_lock = threading.Lock()


def phase_model(version: PhaseFunctionVersionPublic) -> TabulatedPhase:
    """The continuous phase function a version's samples stand for (cached by content hash).

    ``phasecat.pipelines.phase.TabulatedPhase``: log-linear in μ between samples,
    constant beyond the table's ends, normalised exactly — the same
    interpolant the photon tracer samples from.
    """
    key = version.content_sha256
    with _phases_lock:
        found = _phases.get(key)
        if found is not None:
            _phases.move_to_end(key)
            return found
    model = TabulatedPhase(version.table.theta, version.table.values)
    with _phases_lock:
        _phases[key] = model
        while len(_phases) > 64:
            _phases.popitem(last=False)
    return model


def _check_grid(n: int) -> int:
    if not 2 <= n <= MAX_N:
        raise ValueError(f"n = {n} must lie in [2, {MAX_N}]")
    return n


def mitsuba_tabulation(version: PhaseFunctionVersionPublic, n: int | None = None) -> Tabulation:
    """The table the Mitsuba export writes: :func:`phasecat.pipelines.render.tabulate_phase` of the version.

    ``n`` None: the adaptive grid (what the previews render with); ``n`` given: exactly ``n`` regular μ
    samples, with the same forward-peak truncation when ``n`` cannot resolve the peak.
    """
    model = phase_model(version)
    if n is None:
        return tabulate_phase(model, tolerance=MITSUBA_TOLERANCE)
    n = _check_grid(n)
    return tabulate_phase(model, tolerance=MITSUBA_TOLERANCE, n_min=n, n_max=n)


def inverse_cdf(version: PhaseFunctionVersionPublic, n: int) -> np.ndarray:
    """μ = F⁻¹(u) at u = linspace(0, 1, n): increasing, first −1, last +1."""
    return np.asarray(phase_model(version).sampling_table(_check_grid(n)), dtype=np.float64)


def cdf_from_inverse(invcdf: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """F(μ) from an inverse-CDF table at u = linspace(0, 1, n) (for round-trip checks)."""
    u = np.linspace(0.0, 1.0, len(invcdf))
    return np.interp(mu, invcdf, u)


# ---------------------------------------------------------------- writers


def to_json(version: PhaseFunctionVersionPublic) -> bytes:
    return version.model_dump_json(indent=1).encode("utf-8")


def to_csv(version: PhaseFunctionVersionPublic) -> bytes:
    t = version.table
    buf = io.StringIO()
    buf.write(f"# phasecat medium={version.medium} channel={t.channel.value} version={version.version}\n")
    buf.write(f"# content_sha256={version.content_sha256} status={version.status.value} g={t.g!r}\n")
    buf.write(
        f"# {NORMALISATION_NOTE}; theta in radians; sigma = standard deviation; measured=0 is extrapolation\n"
    )
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["theta_rad", "theta_deg", "p_sr", "sigma_sr", "measured"])
    for i, th in enumerate(t.theta):
        sigma = "" if t.sigma is None else repr(t.sigma[i])
        measured = "" if t.measured is None else str(int(t.measured[i]))
        w.writerow([repr(th), repr(math.degrees(th)), repr(t.values[i]), sigma, measured])
    return buf.getvalue().encode("utf-8")


def to_npz(version: PhaseFunctionVersionPublic) -> bytes:
    t = version.table
    arrays: dict[str, Any] = {
        "theta": np.asarray(t.theta, dtype=np.float64),
        "values": np.asarray(t.values, dtype=np.float64),
        "g": np.float64(t.g),
        "metadata": np.array(
            json.dumps(
                {
                    "medium": version.medium,
                    "channel": t.channel.value,
                    "version": version.version,
                    "status": version.status.value,
                    "content_sha256": version.content_sha256,
                    "normalization": t.normalization.value,
                    "units": {"theta": "rad", "values": "sr^-1", "sigma": "sr^-1"},
                    "note": NORMALISATION_NOTE,
                }
            )
        ),
    }
    if t.sigma is not None:
        arrays["sigma"] = np.asarray(t.sigma, dtype=np.float64)
    if t.measured is not None:
        arrays["measured"] = np.asarray(t.measured, dtype=bool)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def to_mitsuba(version: PhaseFunctionVersionPublic, *, n: int | None = None) -> bytes:
    """A Mitsuba 3 ``<phase type="tabphase">`` element (paste it into a ``homogeneous`` medium).

    ``values`` are p on a regular μ grid from −1 (first, backward) to +1 (last,
    forward), chosen by :func:`mitsuba_tabulation`; Mitsuba renormalises them by
    the trapezoid rule in μ, so their scale does not matter — we still write p in
    sr⁻¹.  When the forward peak was cut flat, the header gives the fraction f of
    scattering moved to the unscattered beam: use σs·(1 − f) with the table.
    """
    tab = mitsuba_tabulation(version, n)
    values = ", ".join(f"{v:.9g}" for v in tab.values)
    peak = (
        f"forward peak truncated: fraction {tab.truncated_fraction:.6g} of scattering goes straight on, "
        f"scale sigma_s by (1 - {tab.truncated_fraction:.6g})"
        if tab.truncated_fraction > 0
        else "no peak truncation"
    )
    header = (
        f"<!-- phasecat {version.medium} channel {version.channel.value} version {version.version} "
        f"(content sha256 {version.content_sha256}); tabphase values on a regular cos(theta) grid "
        f"of {tab.n} points from -1 (backward) to +1 (forward), resolution {2.0 / (tab.n - 1):.3g} in cos(theta); "
        f"g = {version.table.g:.6g}, g of the table = {tab.g_table:.6g}, relative error of sigma_s(1 - g) "
        f"{tab.transport_error:.2g}; {peak}; {NORMALISATION_NOTE} -->\n"
    )
    body = (
        f'<phase type="tabphase" id="phasecat-{version.medium}-{version.channel.value}-v{version.version}">\n'
        f'    <string name="values" value="{values}"/>\n'
        "</phase>\n"
    )
    return (header + body).encode("utf-8")


def to_mcx(version: PhaseFunctionVersionPublic, *, n: int = MCX_DEFAULT_N) -> bytes:
    """MCX's ``invcdf``: μ = F⁻¹(u) at u = linspace(0, 1, n), increasing, within [−1, 1]."""
    inv = inverse_cdf(version, n)
    doc = {
        "medium": version.medium,
        "channel": version.channel.value,
        "version": version.version,
        "content_sha256": version.content_sha256,
        "g": version.table.g,
        "convention": "invcdf[k] = cos(theta) at cumulative probability u = k/(n-1), k = 0..n-1; "
        "increasing from -1 to 1 (pmcx cfg['invcdf'])",
        "invcdf": [float(f"{v:.12g}") for v in inv],
    }
    return json.dumps(doc, indent=1).encode("utf-8")


def render(version: PhaseFunctionVersionPublic, fmt: str, *, n: int | None = None) -> bytes:
    if fmt == "json":
        return to_json(version)
    if fmt == "csv":
        return to_csv(version)
    if fmt == "npz":
        return to_npz(version)
    if fmt == "mitsuba":
        return to_mitsuba(version, n=n)
    if fmt == "mcx":
        return to_mcx(version, n=n or MCX_DEFAULT_N)
    raise ValueError(f"format {fmt!r} is not one of {sorted(FORMATS)}")


# ---------------------------------------------------------------- a whole medium, for renderers

#: format → (media type, file extension) of a medium's renderer export
MEDIUM_FORMATS: dict[str, tuple[str, str]] = {
    "mitsuba": ("application/xml", "xml"),
    "json": ("application/json", "json"),
    "csv": ("text/csv; charset=utf-8", "csv"),
}


def medium_export_name(slug: str, ref: str | int, fmt: str) -> str:
    """File name of a medium's renderer export, e.g. ``milk_latest_renderer.xml``."""
    return f"{slug}_{ref}_renderer.{MEDIUM_FORMATS[fmt][1]}"


def estimated_coefficients(version: PhaseFunctionVersionPublic | None, ch: Channel) -> ChannelCoefficients | None:
    """σt, σs of ``ch`` as the version's measurement estimated them (its diagnostics), else None."""
    measurement = version.measurement if version is not None else None
    for diag in measurement.diagnostics if measurement is not None else []:
        if diag.get("channel") == ch.value and diag.get("coefficients_estimated"):
            try:
                return ChannelCoefficients.model_validate(diag["coefficients_estimated"])
            except ValueError:
                return None
    return None


def stated_dilution(medium: MediumPublic, versions: list[PhaseFunctionVersionPublic]) -> float | None:
    """The measured sample's dilution factor: the medium's conditions, else the first version's provenance."""
    if medium.conditions is not None and medium.conditions.dilution is not None:
        return float(medium.conditions.dilution)
    for v in versions:
        prov = v.table.provenance
        d = (prov.conditions or {}).get("dilution") if prov is not None else None
        if d is not None:
            return float(d)
    return None


def medium_document(allc: MediumPhaseFunctions, medium: MediumPublic) -> dict[str, Any]:
    """The renderer export document (:func:`phasecat.pipelines.render.export.renderer_export`) of a
    medium's channels: a channel without a version borrows G's (or the nearest) table, with a note; σt, σs
    from the medium's record, else what the channel's measurement estimated."""
    found = {v.channel: v for v in allc.channels}
    notes: list[str] = []
    channels: dict[str, tuple[Any, float, float]] = {}
    missing = []
    for ch in Channel:
        src = ch if ch in found else next(c for c in (Channel.G, Channel.R, Channel.B) if c in found)
        if src != ch:
            notes.append(f"channel {ch.value} has no version: {src.value}'s table")
        coeff = medium.coefficients.get(ch) or estimated_coefficients(found.get(ch), ch)
        if coeff is None:
            missing.append(ch.value)
            continue
        channels[ch.value] = (found[src].table, coeff.sigma_t, coeff.sigma_s)
    if missing:
        raise ValueError(f"medium {medium.slug!r} has no σt, σs for channel(s) {', '.join(missing)}: set them with "
                         "'phasecat catalogue medium set --sigma-t … --sigma-s …'")
    return renderer.renderer_export(
        channels, dilution=stated_dilution(medium, allc.channels), medium=medium.slug,
        versions={v.channel.value: v.version for v in allc.channels}, notes=notes,
    )


def render_medium(allc: MediumPhaseFunctions, medium: MediumPublic, fmt: str, *, unit_mm: float = 1.0) -> bytes:
    """A medium's renderer export as ``mitsuba`` (scene file, one medium per channel), ``json`` or ``csv``."""
    if fmt not in MEDIUM_FORMATS:
        raise ValueError(f"format {fmt!r} is not one of {sorted(MEDIUM_FORMATS)} (a whole medium's export)")
    doc = medium_document(allc, medium)
    if fmt == "mitsuba":
        return renderer.export_mitsuba_xml(doc, unit_mm=unit_mm)
    return renderer.export_json(doc) if fmt == "json" else renderer.export_csv(doc)


# ---------------------------------------------------------------- readers (round trips, clients)


def read_csv(data: bytes) -> dict[str, np.ndarray]:
    lines = [ln for ln in data.decode("utf-8").splitlines() if ln and not ln.startswith("#")]
    rows = list(csv.DictReader(lines))
    out = {
        "theta": np.array([float(r["theta_rad"]) for r in rows]),
        "values": np.array([float(r["p_sr"]) for r in rows]),
    }
    if rows and rows[0]["sigma_sr"] != "":
        out["sigma"] = np.array([float(r["sigma_sr"]) for r in rows])
    if rows and rows[0]["measured"] != "":
        out["measured"] = np.array([r["measured"] == "1" for r in rows])
    return out


def read_npz(data: bytes) -> dict[str, Any]:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        out: dict[str, Any] = {k: z[k] for k in z.files}
    out["metadata"] = json.loads(str(out["metadata"]))
    return out


def read_mitsuba(data: bytes) -> np.ndarray:
    """The ``values`` of a tabphase snippet as floats (μ from −1 to +1)."""
    root = ElementTree.fromstring(data.decode("utf-8"))
    if root.tag != "phase" or root.get("type") != "tabphase":
        raise ValueError(f"not a tabphase element: <{root.tag} type={root.get('type')!r}>")
    node = root.find("string[@name='values']")
    if node is None:
        raise ValueError("tabphase snippet has no values")
    return np.array([float(v) for v in str(node.get("value")).split(",")])


def read_mcx(data: bytes) -> np.ndarray:
    return np.asarray(json.loads(data)["invcdf"], dtype=np.float64)
