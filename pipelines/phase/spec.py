"""The one reader of phase specs: text specs, table records and per-channel mappings → phase models.

* :func:`parse_phase_spec` — a text spec: ``hg:G``, ``2hg:W,G1,G2``,
  ``mie:d=1.0um,m=1.1[,sigma=0.3][,wl=550nm]`` or ``table:FILE`` (see its docstring for every key).
* :func:`coerce_phase` — whatever a caller may pass as "a phase function" (a model, a spec, a
  ``schemas.PhaseFunctionTable``, a mapping with ``theta`` and ``values``) → one model for a channel.
* :func:`phase_per_channel` — the same, or a mapping channel → any of those, → one model per channel.
* :data:`CHANNELS` — the channel names ``("R", "G", "B")`` (from :class:`phasecat.schemas.Channel`).

Every malformed input raises ``ValueError`` naming the bad value.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np

from phasecat.schemas.common import CHANNELS

from .._validation import finite_number
from .mie import _MIE_X_STEP, CHANNEL_WAVELENGTHS_NM, MiePhase
from .models import HenyeyGreenstein, PhaseModel, TabulatedPhase, TwoLobeHG

__all__ = ["CHANNELS", "coerce_phase", "parse_phase_spec", "phase_per_channel"]

_LENGTH_UNITS_UM = {"um": 1.0, "µm": 1.0, "μm": 1.0, "nm": 1e-3, "mm": 1e3}
_WAVELENGTH_UNITS_NM = {"nm": 1.0, "um": 1e3, "µm": 1e3, "μm": 1e3}


def _with_unit(key: str, text: str, units: Mapping[str, float], default: str) -> float:
    m = re.fullmatch(r"\s*([-+0-9.eE]+)\s*([a-zA-Zµμ]*)\s*", text)
    if not m:
        raise ValueError(f"mie spec: {key}={text!r} is not a number with an optional unit")
    unit = m.group(2) or default
    if unit not in units:
        raise ValueError(f"mie spec: {key}={text!r} has unit {unit!r}; use one of {sorted(units)}")
    return finite_number(f"mie spec {key}", m.group(1)) * units[unit]


def _parse_floats(kind: str, body: str, count: int, names: Sequence[str]) -> list[float]:
    parts = [p.strip() for p in body.split(",")]
    if len(parts) != count:
        raise ValueError(f"{kind} spec needs {count} comma-separated numbers ({', '.join(names)}), got {body!r}")
    out = []
    for nm, p in zip(names, parts, strict=True):
        try:
            v = float(p)
        except ValueError:
            raise ValueError(f"{kind} spec: {nm} = {p!r} is not a number") from None
        if not math.isfinite(v):
            raise ValueError(f"{kind} spec: {nm} = {p!r} must be finite")
        out.append(v)
    return out


def _load_table(body: str, channel: str | None, base_dir: Path | None) -> TabulatedPhase:
    text = body.strip()
    if text.startswith("{"):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"table spec: inline JSON is invalid ({exc})") from None
        return TabulatedPhase.from_record(_pick_channel(data, channel, "inline table"))
    path = Path(text)
    if base_dir is not None and not path.is_absolute():
        path = base_dir / path
    if not path.is_file():
        raise ValueError(f"table spec: file {text!r} does not exist")
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise ValueError(f"table spec: {text!r} is not valid JSON ({exc})") from None
        return TabulatedPhase.from_record(_pick_channel(data, channel, text), source=text)
    rows: list[tuple[float, float]] = []
    for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        cells = [c.strip() for c in re.split(r"[,;\s]+", line) if c.strip()]
        try:
            a, b = float(cells[0]), float(cells[1])
        except (ValueError, IndexError):
            if not rows:  # a header line
                continue
            raise ValueError(f"table spec: {text}:{lineno}: expected 'theta_rad, p' but got {line!r}") from None
        rows.append((a, b))
    if not rows:
        raise ValueError(f"table spec: {text!r} holds no (theta, p) rows")
    arr = np.asarray(rows)
    return TabulatedPhase(arr[:, 0], arr[:, 1], source=text)


def _pick_channel(data: Any, channel: str | None, what: str) -> Any:
    if isinstance(data, Mapping) and "theta" not in data:
        tables = data.get("tables", data)
        if isinstance(tables, Mapping):
            if channel is None:
                raise ValueError(f"table spec: {what} holds tables for {sorted(tables)}; say which channel")
            if channel not in tables:
                raise ValueError(f"table spec: {what} has no table for channel {channel!r} (has {sorted(tables)})")
            return tables[channel]
        if isinstance(tables, list):
            for t in tables:
                if isinstance(t, Mapping) and t.get("channel") == channel:
                    return t
            raise ValueError(f"table spec: {what} has no table for channel {channel!r}")
    return data


def _mie_from_spec(spec: str, body: str, channel: str | None) -> MiePhase:
    """The ``mie:`` branch of :func:`parse_phase_spec` (``body`` is the text after ``mie:``)."""
    opts: dict[str, str] = {}
    for part in body.split(","):
        key, eq, val = part.partition("=")
        key = key.strip().lower()
        if not eq or not key or not val.strip():
            raise ValueError(f"mie spec: {part.strip()!r} is not KEY=VALUE (in {spec!r})")
        if key in opts:
            raise ValueError(f"mie spec: key {key!r} given twice")
        opts[key] = val.strip()
    allowed = {"d", "m", "wl", "nmed", "sigma", "nsizes", "xstep"}
    unknown = sorted(set(opts) - allowed)
    if unknown:
        raise ValueError(f"mie spec: unknown key(s) {unknown}; allowed {sorted(allowed)}")
    for req in ("d", "m"):
        if req not in opts:
            raise ValueError(f"mie spec: missing {req}= (in {spec!r})")
    d_um = _with_unit("d", opts["d"], _LENGTH_UNITS_UM, "um")
    try:
        m_rel = complex(opts["m"].replace(" ", ""))
    except ValueError:
        raise ValueError(f"mie spec: m={opts['m']!r} is not a number") from None
    if "wl" in opts:
        wl = _with_unit("wl", opts["wl"], _WAVELENGTH_UNITS_NM, "nm")
    elif channel is not None:
        wl = CHANNEL_WAVELENGTHS_NM[channel]
    else:
        raise ValueError("mie spec: missing wl= (or pass channel='R'|'G'|'B')")
    nmed = finite_number("mie spec nmed", opts.get("nmed", "1.33"))
    sigma = finite_number("mie spec sigma", opts["sigma"]) if "sigma" in opts else None
    try:
        nsizes = int(opts.get("nsizes", "32"))
    except ValueError:
        raise ValueError(f"mie spec: nsizes={opts['nsizes']!r} is not an integer") from None
    xstep = finite_number("mie spec xstep", opts.get("xstep", repr(_MIE_X_STEP)))
    return MiePhase(m_rel, wl, d_um, n_medium=nmed, sigma_ln=sigma, n_sizes=nsizes, x_step=xstep)


def parse_phase_spec(spec: str, *, channel: str | None = None, base_dir: str | Path | None = None) -> PhaseModel:
    """Build a phase model from a short text spec.

    - ``hg:G`` — Henyey–Greenstein, e.g. ``hg:0.9``.
    - ``2hg:W,G1,G2`` — w·HG(g1) + (1−w)·HG(g2), e.g. ``2hg:0.8,0.9,-0.3``.
    - ``mie:KEY=VALUE,...`` — spheres (:class:`MiePhase`).  Keys: ``d`` diameter (unit ``um``
      default, or ``nm``/``mm``), ``m`` relative index (``1.2`` or complex ``1.2-0.001j``),
      ``wl`` vacuum wavelength (``nm`` default, or ``um``), ``nmed`` index of the liquid (1.33),
      ``sigma`` σ of ln d for a log-normal size distribution, ``nsizes`` / ``xstep`` the least
      number of sizes and the size-parameter step of its average.
      E.g. ``mie:d=1.0um,m=1.2,wl=550nm`` or ``mie:d=0.8um,m=1.1,sigma=0.3``.  Without ``wl``
      the wavelength of ``channel`` is used (R/G/B = 600/540/460 nm, :data:`CHANNEL_WAVELENGTHS_NM`),
      so one spec gives the per-channel models of a frame.
    - ``table:FILE`` — CSV/whitespace text with columns θ (radians) and p (header and ``#``
      comments allowed), or JSON with keys ``theta`` and ``values`` (a ``PhaseFunctionTable``), or
      a JSON mapping channel → such a table (``channel`` picks one); ``table:{...}`` is inline JSON.
      Relative paths are taken from ``base_dir`` when given.

    Any scale of the table values is accepted: tables are normalised exactly.  A malformed spec
    raises ValueError naming the bad part.
    """
    if not isinstance(spec, str):
        raise ValueError(f"phase spec = {spec!r} must be a string such as 'hg:0.9'")
    kind, sep, body = spec.strip().partition(":")
    kind = kind.strip().lower()
    if not sep:
        raise ValueError(f"phase spec {spec!r} has no 'kind:' prefix (hg:, 2hg:, mie:, table:)")
    if channel is not None and channel not in CHANNELS:
        raise ValueError(f"channel = {channel!r} is not one of {', '.join(CHANNELS)}")
    if kind == "hg":
        (g,) = _parse_floats("hg", body, 1, ["g"])
        return HenyeyGreenstein(g)
    if kind == "2hg":
        w, g1, g2 = _parse_floats("2hg", body, 3, ["weight", "g1", "g2"])
        return TwoLobeHG(w, g1, g2)
    if kind == "mie":
        return _mie_from_spec(spec, body, channel)
    if kind == "table":
        if not body.strip():
            raise ValueError("table spec: missing FILE after 'table:'")
        return _load_table(body, channel, None if base_dir is None else Path(base_dir))
    raise ValueError(f"phase spec {spec!r}: unknown kind {kind!r}; use hg:, 2hg:, mie: or table:")


# --------------------------------------------------------------------------------------------
# the coercer: whatever stands for a phase function → a model per channel
# --------------------------------------------------------------------------------------------


def _holds_channels(phase: Any) -> bool:
    """A mapping channel → phase (rather than one table with ``theta`` and ``values``)."""
    return isinstance(phase, Mapping) and "theta" not in phase and "values" not in phase


def _short_repr(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def coerce_phase(
    phase: Any,
    channel: str | None = None,
    *,
    name: str = "phase",
    base_dir: str | Path | None = None,
) -> PhaseModel:
    """One phase model from any of the forms a phase function is passed around in.

    Parameters
    ----------
    phase : PhaseModel, str, PhaseFunctionTable or mapping
        One of:

        - a model — anything with a callable ``pdf`` — returned unchanged;
        - a text spec such as ``"hg:0.9"``, ``"2hg:0.8,0.9,-0.3"``, ``"mie:d=1.0um,m=1.1"`` or
          ``"table:FILE"`` (:func:`parse_phase_spec`);
        - a ``schemas.PhaseFunctionTable`` or a mapping with ``theta`` (radians) and ``values``
          (sr⁻¹, any scale: renormalised), which becomes a :class:`TabulatedPhase`;
        - a mapping channel → any of the above, from which ``channel`` picks its entry.
    channel : {"R", "G", "B"}, optional
        The channel the model is for: it picks the entry of a per-channel mapping, gives a ``mie:``
        spec without ``wl`` its wavelength (:data:`CHANNEL_WAVELENGTHS_NM`, nm) and picks the
        channel's table of a ``table:`` file that holds one per channel.
    name : str, default "phase"
        What ``phase`` is called in error messages, e.g. ``"media['R']"``.
    base_dir : str or Path, optional
        Folder that relative ``table:`` paths are taken from.

    Returns
    -------
    PhaseModel
        p(θ) in sr⁻¹ with ∫ p dω = 1 (a model passed in is returned as it is).

    Raises
    ------
    ValueError
        If ``phase`` is none of the above, or a spec, table or mapping is malformed; the message
        names the bad value.

    Examples
    --------
    >>> coerce_phase("hg:0.9").mean_cosine()
    0.9
    >>> coerce_phase({"R": "hg:0.5", "G": "hg:0.6", "B": "hg:0.7"}, "G").spec()
    'hg:0.6'
    """
    if isinstance(phase, str):
        return parse_phase_spec(phase, channel=channel, base_dir=base_dir)
    if callable(getattr(phase, "pdf", None)):
        return cast(PhaseModel, phase)
    if _holds_channels(phase):
        if channel is None:
            raise ValueError(f"{name} holds one phase per channel ({sorted(map(str, phase))}); say which channel")
        if channel not in phase:
            raise ValueError(f"{name} has no model for channel {str(channel)!r} (has {sorted(map(str, phase))})")
        return coerce_phase(phase[channel], channel, name=f"{name}[{str(channel)!r}]", base_dir=base_dir)
    if isinstance(phase, Mapping) or (hasattr(phase, "theta") and hasattr(phase, "values")):
        return TabulatedPhase.from_record(phase)
    raise ValueError(
        f"{name} = {_short_repr(phase)} (of type {type(phase).__name__}) is neither a phase model, "
        "a PhaseFunctionTable, a mapping with 'theta' and 'values' nor a spec such as 'hg:0.9'"
    )


def phase_per_channel(
    phase: Any,
    channels: Sequence[str] = CHANNELS,
    *,
    name: str = "phase",
    base_dir: str | Path | None = None,
) -> dict[str, PhaseModel]:
    """One phase model per channel, from one phase for all channels or a mapping channel → phase.

    Parameters
    ----------
    phase : PhaseModel, str, PhaseFunctionTable or mapping
        Anything :func:`coerce_phase` takes.  A text spec is read once per channel, so ``mie:``
        without ``wl`` gets each channel's wavelength and a ``table:`` file with one table per
        channel gives each its own; a model or table serves every channel.  A mapping channel →
        phase (keys ``"R"``, ``"G"``, ``"B"`` or :class:`phasecat.schemas.Channel`) must hold every
        channel of ``channels``; other keys are ignored.
    channels : sequence of {"R", "G", "B"}, default :data:`CHANNELS`
        The channels wanted, in the order of the result.
    name : str, default "phase"
        What ``phase`` is called in error messages.
    base_dir : str or Path, optional
        Folder that relative ``table:`` paths are taken from.

    Returns
    -------
    dict of str to PhaseModel
        ``{channel: model}`` in the order of ``channels`` (p in sr⁻¹, ∫ p dω = 1).

    Raises
    ------
    ValueError
        If a channel of the mapping is missing (all missing channels are named) or an entry is not
        a phase function (see :func:`coerce_phase`).

    Examples
    --------
    >>> models = phase_per_channel("mie:d=1.0um,m=1.1")
    >>> [m.wavelength_nm for m in models.values()]
    [600.0, 540.0, 460.0]
    """
    if _holds_channels(phase):
        missing = [c for c in channels if c not in phase]
        if missing:
            raise ValueError(f"{name} has no model for channel(s) {missing}")
        return {c: coerce_phase(phase[c], c, name=f"{name}[{str(c)!r}]", base_dir=base_dir) for c in channels}
    return {c: coerce_phase(phase, c, name=name, base_dir=base_dir) for c in channels}
