"""The medium of a preview: its channels, which of them share a render, and their Mitsuba medium.

``tabphase`` is monochrome, so each distinct channel — its σt, σs and phase table — is rendered on its
own with grey coefficients and keeps its plane of the image; channels that are identical are rendered
once (for σs = 0 only σt counts: the phase function never enters).  Three equal channels cost one
render.  Rendering channels that share only the phase function together, with chromatic coefficients
(``channel_grouping="phase"``), is offered but measured to be less efficient (bench/bench_render.py).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from phasecat.pipelines._validation import finite_number
from phasecat.pipelines.phase import CHANNELS, coerce_phase

from .tabphase import Tabulation, _tabphase_string, tabulate_phase

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class _Channel:
    name: str
    sigma_t: float
    sigma_s: float
    tab: Tabulation | None  # None: does not scatter


@dataclass(frozen=True)
class PhaseGroup:
    """Channels rendered together in one Mitsuba render (identical channels, see :func:`_group`)."""

    channels: tuple[str, ...]
    table_points: int  #: size of the tabphase grid (0: no scattering in this group)
    g: float  #: mean cosine of the phase function as given
    g_table: float  #: mean cosine Mitsuba samples
    truncated_fraction: float
    transport_error: float
    sigma_t: dict[str, float] = field(default_factory=dict)  #: as rendered (after density scale, delta-M), mm⁻¹
    sigma_s: dict[str, float] = field(default_factory=dict)


def _finite_nonneg(name: str, value: Any) -> float:
    v = finite_number(name, value, "mm⁻¹")
    if v < 0:
        raise ValueError(f"{name} = {value!r} must be a finite number ≥ 0 (mm⁻¹)")
    return v


def _parse_media(media: Mapping[Any, Any], density_scale: float, tolerance: float) -> list[_Channel]:
    if not isinstance(media, Mapping):
        raise ValueError(f"media must map channel → (phase, sigma_t, sigma_s), got {type(media).__name__}")
    by_name: dict[str, Any] = {}
    for key, spec in media.items():
        name = str(getattr(key, "value", key))
        if name not in CHANNELS:
            raise ValueError(f"media: channel {key!r} is not one of R, G, B")
        by_name[name] = spec
    missing = [c for c in CHANNELS if c not in by_name]
    if missing:
        raise ValueError(f"media: channels {missing} are missing; a preview needs R, G and B")
    out = []
    tabs: dict[int, Tabulation] = {}
    for name in CHANNELS:
        spec = by_name[name]
        if not isinstance(spec, tuple | list) or len(spec) != 3:
            raise ValueError(f"media[{name!r}] must be (phase, sigma_t, sigma_s), got {spec!r:.80}")
        phase, st, ss = spec
        sigma_t = _finite_nonneg(f"media[{name!r}].sigma_t", st) * density_scale
        sigma_s = _finite_nonneg(f"media[{name!r}].sigma_s", ss) * density_scale
        if sigma_s > sigma_t * (1.0 + 1e-12):
            raise ValueError(
                f"media[{name!r}]: sigma_s = {ss!r} mm⁻¹ exceeds sigma_t = {st!r} mm⁻¹ (albedo > 1 is unphysical)"
            )
        sigma_s = min(sigma_s, sigma_t)
        try:
            model = coerce_phase(phase, name, name=f"media[{name!r}]")
            # the same object for several channels is tabulated once
            tab = tabs.get(id(phase)) or tabulate_phase(model, tolerance=tolerance)
        except ValueError as exc:
            raise ValueError(f"media[{name!r}].phase: {exc}") from None
        tabs[id(phase)] = tab
        out.append(_Channel(name, sigma_t, sigma_s, tab if sigma_s > 0 else None))
    return out


def _group(channels: list[_Channel], mode: str) -> tuple[list[list[_Channel]], list[str]]:
    """Which channels share one render.

    ``identical`` (default): channels with the same σt, σs and phase table (σs = 0: the same σt; the phase
    never enters) — each group is rendered with grey coefficients.  ``phase``: channels with the same phase
    table, rendered with chromatic σt and albedo; non-scattering channels join the first group.  Measured
    in bench/bench_render.py: Mitsuba's chromatic media cost more per sample and are noisier, so
    ``phase`` is never more efficient than separate grey renders (1.1× to 3× less).
    """
    notes: list[str] = []
    if mode == "identical":
        by_key: dict[tuple[float, float, bytes], list[_Channel]] = {}
        for ch in channels:
            key = (ch.sigma_t, ch.sigma_s, b"" if ch.tab is None else ch.tab.key())
            by_key.setdefault(key, []).append(ch)
        out = list(by_key.values())
        for grp in out:
            if len(grp) > 1:
                what = "σt (no scattering)" if grp[0].tab is None else "σt, σs and phase function"
                notes.append(f"channels {', '.join(c.name for c in grp)} have the same {what}: rendered once")
        return out, notes
    groups: dict[bytes, list[_Channel]] = {}
    passive: list[_Channel] = []
    for ch in channels:
        if ch.tab is None:
            passive.append(ch)
        else:
            groups.setdefault(ch.tab.key(), []).append(ch)
    out = list(groups.values())
    if not out:
        out = [passive]
        notes.append("no channel scatters (σs = 0): one render, phase functions unused")
    elif passive:
        out[0] = sorted(out[0] + passive, key=lambda c: CHANNELS.index(c.name))
        notes.append(
            f"channel{'s' if len(passive) > 1 else ''} {', '.join(c.name for c in passive)} "
            f"{'do' if len(passive) > 1 else 'does'} not scatter (σs = 0): rendered with "
            f"{', '.join(c.name for c in out[0] if c not in passive)}"
        )
    for grp in out:
        if len(grp) > 1 and all(c.tab is not None for c in grp):
            notes.append(f"channels {', '.join(c.name for c in grp)} share one phase function: rendered once")
    return out, notes



def _medium_dict(group: list[_Channel], tab_values: FloatArray | None) -> tuple[dict[str, Any], dict[str, float], dict[str, float]]:
    """Homogeneous medium for one group: its channels' coefficients, the others copy the first one."""
    lead = group[0]
    names = {c.name: c for c in group}
    st = [names.get(n, lead).sigma_t for n in CHANNELS]
    ss = [names.get(n, lead).sigma_s for n in CHANNELS]
    scale = max(st)
    albedo = [s / t if t > 0 else 0.0 for s, t in zip(ss, st, strict=True)]
    medium: dict[str, Any] = {
        "type": "homogeneous",
        # Mitsuba's RGB values are bounded by 1: the magnitude goes into 'scale'
        "scale": float(scale) if scale > 0 else 1.0,
        "sigma_t": {"type": "rgb", "value": [t / scale if scale > 0 else 0.0 for t in st]},
        "albedo": {"type": "rgb", "value": albedo},
        "phase": {"type": "isotropic"} if tab_values is None else {"type": "tabphase", "values": _tabphase_string(tab_values)},
    }
    return medium, {c.name: c.sigma_t for c in group}, {c.name: c.sigma_s for c in group}


def _depth_warnings(channels: list[_Channel], radius_mm: float, max_depth: int) -> list[str]:
    """Notes for channels whose walks outgrow ``max_depth``: a diffusive walk needs about
    (R / l_tr)² transport steps of 1 / (1 − g) scatterings each to leave a body of radius R."""
    out = []
    for c in channels:
        if c.tab is None or c.sigma_s <= 0:
            continue
        one_minus_g = max(1.0 - c.tab.g_model, 1e-3)
        steps = c.sigma_s**2 * one_minus_g * radius_mm**2
        if steps > max_depth / 4:
            out.append(
                f"channel {c.name}: a walk needs ~{steps:.3g} scatterings to leave the liquid, max_depth is "
                f"{max_depth}: truncated paths darken the image (raise max_depth or lower density_scale)"
            )
    return out



def _delta_m(group: list[_Channel], notes: list[str]) -> tuple[list[_Channel], Tabulation | None, float]:
    """A group's channels as rendered, its phase table and the fraction f of the table's cut forward peak.

    Where :func:`tabulate_phase` cut the peak flat (f > 0), its mass goes on unscattered: σs′ = σs(1 − f),
    σt′ = σt − σs f (mm⁻¹), and ``notes`` says so.
    """
    tab = next((c.tab for c in group if c.tab is not None), None)
    f = tab.truncated_fraction if tab is not None else 0.0
    if f > 0:
        # delta-M: the cut peak's mass goes on unscattered
        group = [_Channel(c.name, c.sigma_t - c.sigma_s * f, c.sigma_s * (1 - f), c.tab) if c.tab else c for c in group]
        notes.append(
            f"forward peak of {', '.join(c.name for c in group)} is narrower than a {tab.n}-point "  # type: ignore[union-attr]
            f"tabphase grid: its {f:.3g} of the scattering treated as unscattered (σs(1 − g) kept)"
        )
    return group, tab, f


def _phase_group(
    group: list[_Channel], tab: Tabulation | None, f: float, sigma_t: dict[str, float], sigma_s: dict[str, float]
) -> PhaseGroup:
    """What a preview reports of one render: its channels, phase table and coefficients as rendered (mm⁻¹)."""
    return PhaseGroup(
        channels=tuple(c.name for c in group),
        table_points=0 if tab is None else tab.n,
        g=float("nan") if tab is None else tab.g_model,
        g_table=float("nan") if tab is None else tab.g_table,
        truncated_fraction=f,
        transport_error=0.0 if tab is None else tab.transport_error,
        sigma_t=sigma_t,
        sigma_s=sigma_s,
    )
