"""Exports of a catalogue version: JSON, CSV, NPZ, Mitsuba 3 ``tabphase``, MCX ``invcdf``.

Every export is normalised to ∫ p dω = 1 (sr⁻¹; the paper's 4π convention is
p_paper = 4π · p) and says so in its header.  Between the stored samples a
table is linear in μ = cosθ — the same rule Mitsuba's ``tabphase`` uses — so
resampling onto a regular μ grid and back only loses what falls between grid
points.  Each export has a reader here; the tests read every one back.
"""

from __future__ import annotations

import csv
import io
import json
import math
from typing import Any
from xml.etree import ElementTree

import numpy as np

from schemas.catalogue import PhaseFunctionVersionPublic

FORMATS: dict[str, tuple[str, str]] = {
    # format → (media type, file extension)
    "json": ("application/json", "json"),
    "csv": ("text/csv; charset=utf-8", "csv"),
    "npz": ("application/octet-stream", "npz"),
    "mitsuba": ("application/xml", "xml"),
    "mcx": ("application/json", "mcx.json"),
}

#: Default μ-grid size of the Mitsuba export.  tabphase interpolates linearly in
#: μ; a forward peak (g ≈ 0.9) needs ~2·10⁴ points to stay within 2·10⁻⁵.
MITSUBA_DEFAULT_N = 20001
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


def _mu_ascending(version: PhaseFunctionVersionPublic) -> tuple[np.ndarray, np.ndarray]:
    """(μ, p) with μ ascending (θ descending), float64."""
    theta = np.asarray(version.table.theta, dtype=np.float64)
    values = np.asarray(version.table.values, dtype=np.float64)
    return np.cos(theta)[::-1].copy(), values[::-1].copy()


def resample_mu(mu_table: np.ndarray, p_table: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """p at ``mu`` by linear interpolation in μ; constant beyond the table's ends."""
    return np.interp(np.asarray(mu, dtype=np.float64), mu_table, p_table)


def regular_mu_values(version: PhaseFunctionVersionPublic, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(μ, p) on ``n`` regular μ samples from −1 (backward) to +1 (forward)."""
    if not 2 <= n <= MAX_N:
        raise ValueError(f"n = {n} must lie in [2, {MAX_N}]")
    mu_t, p_t = _mu_ascending(version)
    mu = np.linspace(-1.0, 1.0, n)
    return mu, resample_mu(mu_t, p_t, mu)


def inverse_cdf_mu(mu_table: np.ndarray, p_table: np.ndarray, n: int) -> np.ndarray:
    """μ = F⁻¹(u) at u = linspace(0, 1, n) for p piecewise linear in μ (exact per segment).

    Within a segment p(μ_a + x) = p_a + s·x, so the mass up to x is
    p_a·x + s·x²/2 and x = 2Δ / (p_a + √(p_a² + 2sΔ)) — the form without
    cancellation.  The result is increasing and within [−1, 1].
    """
    if not 2 <= n <= MAX_N:
        raise ValueError(f"n = {n} must lie in [2, {MAX_N}]")
    mu = np.concatenate(([-1.0], mu_table, [1.0]))
    p = np.concatenate(([p_table[0]], p_table, [p_table[-1]]))
    keep = np.concatenate(([True], np.diff(mu) > 0))
    mu, p = mu[keep], p[keep]
    dmu = np.diff(mu)
    mass = 0.5 * (p[1:] + p[:-1]) * dmu
    cdf = np.concatenate(([0.0], np.cumsum(mass)))
    total = cdf[-1]
    if not total > 0:
        raise ValueError("phase function has no mass; cannot build an inverse CDF")
    u = np.linspace(0.0, 1.0, n) * total
    k = np.clip(np.searchsorted(cdf, u, side="right") - 1, 0, len(dmu) - 1)
    delta = u - cdf[k]
    pa = p[k]
    slope = (p[k + 1] - p[k]) / dmu[k]
    disc = np.maximum(pa * pa + 2.0 * slope * delta, 0.0)
    denom = pa + np.sqrt(disc)
    x = np.divide(2.0 * delta, denom, out=np.zeros_like(delta), where=denom > 0)
    out = np.clip(mu[k] + np.minimum(x, dmu[k]), -1.0, 1.0)
    out[0], out[-1] = mu[0], mu[-1]
    return np.maximum.accumulate(out)


def cdf_from_inverse(invcdf: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """F(μ) from an inverse-CDF table at u = linspace(0, 1, n) (for round-trip checks)."""
    u = np.linspace(0.0, 1.0, len(invcdf))
    return np.interp(mu, invcdf, u)


def cdf_mu(mu_table: np.ndarray, p_table: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """F(μ) = ∫_{−1}^{μ} p dμ' / ∫_{−1}^{1} p dμ' for p piecewise linear in μ."""
    grid = np.union1d(np.concatenate(([-1.0], mu_table, [1.0])), mu)
    pg = resample_mu(mu_table, p_table, grid)
    c = np.concatenate(([0.0], np.cumsum(0.5 * (pg[1:] + pg[:-1]) * np.diff(grid))))
    return np.interp(mu, grid, c / c[-1])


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


def to_mitsuba(version: PhaseFunctionVersionPublic, *, n: int = MITSUBA_DEFAULT_N) -> bytes:
    """A Mitsuba 3 ``<phase type="tabphase">`` element (paste it into a ``homogeneous`` medium).

    ``values`` are p on a regular μ grid from −1 (first, backward) to +1 (last,
    forward); Mitsuba renormalises them by the trapezoid rule in μ, so their
    scale does not matter — we still write p in sr⁻¹.
    """
    _, p = regular_mu_values(version, n)
    values = ", ".join(f"{v:.9g}" for v in p)
    header = (
        f"<!-- phasecat {version.medium} channel {version.channel.value} version {version.version} "
        f"(content sha256 {version.content_sha256}); tabphase values on a regular cos(theta) grid "
        f"of {n} points from -1 (backward) to +1 (forward); {NORMALISATION_NOTE}; g = {version.table.g:.6g} -->\n"
    )
    body = (
        f'<phase type="tabphase" id="phasecat-{version.medium}-{version.channel.value}-v{version.version}">\n'
        f'    <string name="values" value="{values}"/>\n'
        "</phase>\n"
    )
    return (header + body).encode("utf-8")


def to_mcx(version: PhaseFunctionVersionPublic, *, n: int = MCX_DEFAULT_N) -> bytes:
    """MCX's ``invcdf``: μ = F⁻¹(u) at u = linspace(0, 1, n), increasing, within [−1, 1]."""
    mu_t, p_t = _mu_ascending(version)
    inv = inverse_cdf_mu(mu_t, p_t, n)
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
        return to_mitsuba(version, n=n or MITSUBA_DEFAULT_N)
    if fmt == "mcx":
        return to_mcx(version, n=n or MCX_DEFAULT_N)
    raise ValueError(f"format {fmt!r} is not one of {sorted(FORMATS)}")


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
