"""Preview images of a medium rendered with its measured phase functions (Mitsuba 3, volumetric path tracing).

:func:`render_preview` puts a homogeneous medium — per channel σt, σs (mm⁻¹) and p(θ) — into one of
three small scenes (scene units are millimetres, so the coefficients go in unchanged):

* ``tank``  — a 44 mm cube of the liquid, turned 30° on a grey floor;
* ``sphere`` — a 48 mm ball of the liquid, floating;
* ``glass`` — a drinking glass (n = 1.5, 2 mm wall) filled 40 mm high, on the floor.

Each scene stands in front of a checkerboard light box (so transmission, absorption colour and the
blur of forward scattering are visible) and under a rectangular top light (so the glow of multiple
scattering is).  The liquid's surface is a dielectric of index ``ior`` (1.33 by default; ``ior = 1``
gives an index-matched, invisible boundary).

Phase functions.  Mitsuba's ``tabphase`` takes p on a regular grid of μ = cosθ from −1 (first entry,
backward) to +1 (last, forward), interpolates linearly in μ and normalises by the trapezoid rule; the
orientation is checked against Mitsuba's own ``hg`` in tests/test_render.py.  A sharp forward peak needs
a fine grid, so the grid is doubled (1 025 … 262 145 points) until the mean cosine of what Mitsuba sees is
within ``phase_tolerance``·(1 − g) of the model's.  A peak narrower than the finest grid can resolve is
cut flat at 8 grid cells and its excess mass f treated as unscattered light (delta-M scaling: σs′ =
σs(1 − f), σt′ = σt − σs f, which keeps the transport coefficient σs(1 − g)).  Catalogue tables are used
as stored, extrapolated parts (``measured`` False) included: they are what fills the sphere.

Colour.  ``tabphase`` is monochrome, so each distinct channel — its σt, σs and phase table — is rendered
on its own with grey coefficients and keeps its plane of the image; channels that are identical are
rendered once (for σs = 0 only σt counts: the phase function never enters).  Three equal channels cost one
render.  Rendering channels that share only the phase function together, with chromatic coefficients
(``channel_grouping="phase"``), is offered but measured to be less efficient (bench/bench_render.py).

Noise.  Samples are taken in passes of equal size with different seeds; the pass-to-pass variance gives
each pixel's standard error.  ``rel_noise`` is either the relative standard error of the image mean
(``noise_metric="mean"``) or the rms standard error of the pixels relative to the image mean
(``"pixel"``, what the eye sees).  With ``target_rel_noise`` passes continue until it is reached or
``max_samples`` is spent.

Concentration.  A phase function is measured on a diluted sample; the preview shows the liquid itself:
``concentration`` (the dilution factor, or read from the measurement conditions) multiplies σt and σs
(coefficients are linear in the number of particles; the phase function does not change).

Denoising.  Intel Open Image Denoise (PyPI's ``pyoidn``, on the CPU) cleans the averaged image, guided by
the first surface's albedo and normal from Mitsuba's ``aov`` integrator.  The noisy image stays in the
result (``image``, ``png_noisy``) next to the denoised one (``denoised``, ``png``): the noise figures
describe the noisy image; the denoiser trades its variance for some blur (bench/bench_render.py).

Mitsuba's variant is chosen on first use, per process, never at import: ``PHASECAT_MITSUBA_VARIANT``
names one; unset (``auto``) it is ``llvm_ad_rgb`` where a libLLVM of version ≥ 16 is installed (Debian's
``libllvm19``; the LLVM variants crash with Debian 12's default libLLVM 14/15, so Dr.Jit is pointed at the
newer library through ``DRJIT_LIBLLVM_PATH``), and ``scalar_rgb`` otherwise or when the LLVM backend fails
to start; the result says which (``variant``, ``renderer``).  ``PHASECAT_RENDER_THREADS`` caps the thread
pool (default: every core) when several worker processes share a machine.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import tempfile
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from phasecat.pipelines._validation import finite_number
from phasecat.pipelines.phase import TabulatedPhase, parse_phase_spec

__all__ = [
    "CHANNELS",
    "RENDERER_VERSION",
    "SCENES",
    "PhaseGroup",
    "RenderOutput",
    "Tabulation",
    "AOV_SAMPLES",
    "concentration_from_conditions",
    "denoise_image",
    "denoiser_available",
    "encode_png",
    "find_libllvm",
    "guide_buffers",
    "mitsuba_variant",
    "parse_dilution",
    "requested_variant",
    "variant_notes",
    "render_backdrop",
    "render_preview",
    "tabulate_phase",
    "tonemap_srgb",
]

#: Bumped whenever the same inputs would give a different image (scenes, lights, tabulation).
RENDERER_VERSION = "2"

SCENES: tuple[str, ...] = ("tank", "sphere", "glass")
CHANNELS: tuple[str, ...] = ("R", "G", "B")

FloatArray = NDArray[np.float64]

#: Grid sizes of the tabphase table: 2^k + 1 from 1 025 to 262 145 points.
TAB_N_MIN = 1025
TAB_N_MAX = 262145
#: width of the flat top of a truncated forward peak, in grid cells
_TRUNCATION_CELLS = 8
#: an adaptive render stops no earlier than this many passes: fewer miss the rare bright paths of a
#: heavy-tailed pixel distribution and underestimate the noise (bench/bench_render.py)
MIN_ADAPTIVE_PASSES = 16
#: index of the glass of the ``glass`` scene
GLASS_IOR = 1.5

_VARIANT_ENV = "PHASECAT_MITSUBA_VARIANT"
_THREADS_ENV = "PHASECAT_RENDER_THREADS"
_LLVM_ENV = "DRJIT_LIBLLVM_PATH"
#: ``auto``: Mitsuba's LLVM variant where a usable libLLVM is installed, else the scalar one
_AUTO = "auto"
_LLVM_VARIANT = "llvm_ad_rgb"
_SCALAR_VARIANT = "scalar_rgb"
#: oldest libLLVM major version Dr.Jit's LLVM backend is used with (Debian 12's default 14 and 15 crash it)
LLVM_MIN_MAJOR = 16
_LIB_DIRS = (
    "/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib", "/usr/local/lib",
)
_LLVM_NAME = re.compile(r"libLLVM(?:-|\.so\.)(\d+)(?:[.\w]*)")
_mi_lock = threading.Lock()
_mi_module: Any = None
_mi_requested: str | None = None  # what the environment asked for when the variant was chosen
_variant_notes: list[str] = []  # why a requested variant was not used


# --------------------------------------------------------------------------------------------
# Mitsuba, initialised lazily
# --------------------------------------------------------------------------------------------


def find_libllvm() -> str | None:
    """A libLLVM that Dr.Jit's LLVM backend can use: ``DRJIT_LIBLLVM_PATH`` if set (and a file), else the
    newest ``libLLVM`` of major version ≥ :data:`LLVM_MIN_MAJOR` in the system library folders, else None."""
    explicit = os.environ.get(_LLVM_ENV, "").strip()
    if explicit:
        return explicit if Path(explicit).is_file() else None
    best: tuple[int, str] | None = None
    for folder in _LIB_DIRS:
        try:
            names = sorted(os.listdir(folder))
        except OSError:
            continue
        for name in names:
            m = _LLVM_NAME.fullmatch(name)
            if m is None or int(m.group(1)) < LLVM_MIN_MAJOR:
                continue
            path = os.path.realpath(os.path.join(folder, name))
            if os.path.isfile(path) and (best is None or int(m.group(1)) > best[0]):
                best = (int(m.group(1)), path)
    return None if best is None else best[1]


def requested_variant() -> str:
    """What ``PHASECAT_MITSUBA_VARIANT`` asks for: a Mitsuba RGB variant, or ``auto`` (unset)."""
    return os.environ.get(_VARIANT_ENV, "").strip() or _AUTO


def mitsuba_variant() -> str:
    """The Mitsuba variant this process renders (or will render) with.

    ``PHASECAT_MITSUBA_VARIANT`` names one; unset (or ``auto``), it is ``llvm_ad_rgb`` where
    :func:`find_libllvm` finds a usable libLLVM and ``scalar_rgb`` otherwise — and ``scalar_rgb`` when the
    LLVM variant was tried in this process and failed.
    """
    requested = requested_variant()
    if _mi_module is not None and _mi_requested == requested:
        return str(_mi_module.variant())
    if requested != _AUTO:
        return requested
    return _LLVM_VARIANT if find_libllvm() is not None else _SCALAR_VARIANT


def variant_notes() -> tuple[str, ...]:
    """Why this process does not render with the variant it asked for (empty when it does)."""
    return tuple(_variant_notes)


def _probe_llvm(mi: Any) -> None:
    """Compile and run one tiny kernel: a broken LLVM backend fails here, not in the first render."""
    import drjit as dr

    x = mi.Float(1.0) + mi.Float(2.0)
    dr.eval(x)
    if float(x[0]) != 3.0:
        raise RuntimeError("the LLVM backend computed 1 + 2 wrongly")


def _mi() -> Any:
    """Import Mitsuba and select the variant, once per process (safe to call after a fork)."""
    global _mi_module, _mi_requested
    with _mi_lock:
        requested = requested_variant()
        if requested != _AUTO and not requested.endswith("_rgb"):
            raise ValueError(
                f"{_VARIANT_ENV} = {requested!r}: the preview renderer needs an RGB variant "
                "(scalar_rgb, llvm_ad_rgb, cuda_ad_rgb) or 'auto'"
            )
        import mitsuba as mi

        if _mi_module is not None and _mi_requested == requested and mi.variant() is not None:
            return mi
        if requested == _AUTO:
            candidates = [_LLVM_VARIANT, _SCALAR_VARIANT] if find_libllvm() is not None else [_SCALAR_VARIANT]
        else:
            if requested not in mi.variants():
                raise ValueError(f"{_VARIANT_ENV} = {requested!r} is not one of Mitsuba's variants {mi.variants()}")
            candidates = [requested]
        notes: list[str] = []
        for variant in candidates:
            if variant not in mi.variants():
                notes.append(f"Mitsuba has no {variant} variant")
                continue
            if variant.startswith("llvm"):
                lib = find_libllvm()
                if lib is not None and not os.environ.get(_LLVM_ENV):
                    # point Dr.Jit at the new library before its LLVM backend starts (not the old default)
                    os.environ[_LLVM_ENV] = lib
            try:
                if mi.variant() != variant:
                    mi.set_variant(variant)
                if variant.startswith("llvm"):
                    _probe_llvm(mi)
            except Exception as exc:  # Dr.Jit raises several types for a missing or broken backend
                if requested != _AUTO:
                    raise RuntimeError(f"{_VARIANT_ENV} = {requested!r} cannot start: {exc}") from exc
                notes.append(f"{variant} unavailable ({str(exc).splitlines()[0][:160]}): rendered with {_SCALAR_VARIANT}")
                continue
            break
        threads = os.environ.get(_THREADS_ENV, "").strip()
        if threads:
            # several render processes on one machine: give each its share of the cores
            if not threads.isdigit() or int(threads) < 1:
                raise ValueError(f"{_THREADS_ENV} = {threads!r} must be a positive integer")
            import drjit as dr

            dr.set_thread_count(int(threads))
        _variant_notes[:] = notes
        _mi_module = mi
        _mi_requested = requested
        return mi


def renderer_name(max_depth: int, rr_depth: int | None = None) -> str:
    import mitsuba as mi

    rr = "" if rr_depth is None else f" rr_depth={rr_depth}"
    return f"mitsuba {mi.__version__} {mitsuba_variant()} volpath max_depth={max_depth}{rr} (phasecat render {RENDERER_VERSION})"


# --------------------------------------------------------------------------------------------
# phase functions → tabphase
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Tabulation:
    """A phase function on Mitsuba's regular μ grid (−1 … +1), with what the tabulation cost in accuracy."""

    values: FloatArray  #: p(μ_i), sr⁻¹ up to scale, μ_i = linspace(−1, 1, n)
    g_model: float  #: mean cosine of the phase function as given
    g_table: float  #: mean cosine of the piecewise-linear table Mitsuba samples (after truncation)
    truncated_fraction: float  #: forward-peak mass f moved to the unscattered beam (0: none)
    transport_error: float  #: relative error of (1 − g)·(1 − f), i.e. of σs(1 − g), through the table

    @property
    def n(self) -> int:
        return int(self.values.size)

    def key(self) -> bytes:
        return self.values.tobytes()


def _linear_mean_cosine(mu: FloatArray, p: FloatArray) -> float:
    """Exact mean cosine of the piecewise-linear interpolant of p(μ) (what tabphase samples)."""
    d = np.diff(mu)
    pa, pb, ma, mb = p[:-1], p[1:], mu[:-1], mu[1:]
    m0 = float(np.sum(d * (pa + pb)) / 2.0)
    m1 = float(np.sum(d * (ma * (2.0 * pa + pb) + mb * (pa + 2.0 * pb))) / 6.0)
    return m1 / m0


def _as_phase_model(name: str, phase: Any, channel: str | None = None) -> Any:
    """A PhaseModel from a model, a ``PhaseFunctionTable`` record, a ``{'theta', 'values'}`` mapping or a spec."""
    if hasattr(phase, "pdf_mu") and hasattr(phase, "mean_cosine"):
        return phase
    if hasattr(phase, "to_unit_sphere"):  # schemas.PhaseFunctionTable (scale does not matter: renormalised)
        return TabulatedPhase.from_record(phase)
    if isinstance(phase, Mapping) or (hasattr(phase, "theta") and hasattr(phase, "values")):
        return TabulatedPhase.from_record(phase)
    if isinstance(phase, str):  # a spec such as "hg:0.9" or "table:FILE"
        return parse_phase_spec(phase, channel=channel)
    raise ValueError(
        f"{name}: phase of type {type(phase).__name__} is neither a phase model, a PhaseFunctionTable, "
        "a mapping with 'theta' and 'values' nor a spec such as 'hg:0.9'"
    )


def _cap_mass(model: Any, x: float) -> float:
    """Probability that 1 − μ < x, from the model's own CDF when it has one."""
    if hasattr(model, "cap_mass"):
        return float(np.asarray(model.cap_mass(np.array([x])))[0])
    xs = np.linspace(0.0, x, 4097)
    return float(2.0 * math.pi * np.trapezoid(model.pdf_mu(1.0 - xs), xs))


def tabulate_phase(
    phase: Any, *, tolerance: float = 1e-3, n_min: int = TAB_N_MIN, n_max: int = TAB_N_MAX
) -> Tabulation:
    """Tabulate ``phase`` for Mitsuba's ``tabphase`` on the coarsest grid that keeps σs(1 − g) within tolerance.

    ``phase``: a phase model (``phasecat.pipelines.phase``), a ``schemas.PhaseFunctionTable`` or a mapping with
    ``theta`` (rad) and ``values`` (sr⁻¹, any scale).  ``tolerance`` bounds |Δ(1 − g)| / (1 − g).
    """
    model = _as_phase_model("phase", phase)
    tol = float(tolerance)
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f"tolerance = {tolerance!r} must be a positive number")
    g = float(model.mean_cosine())
    if not math.isfinite(g) or abs(g) > 1.0 + 1e-9:
        raise ValueError(f"phase mean cosine = {g!r} is not a finite number in [-1, 1]")
    one_minus_g = max(1.0 - g, 1e-12)
    n = int(n_min)
    while True:
        mu = np.linspace(-1.0, 1.0, n)
        p = np.asarray(model.pdf_mu(mu), dtype=np.float64)
        _check_values(p)
        g_tab = _linear_mean_cosine(mu, p)
        err = abs(g_tab - g) / one_minus_g
        if err <= tol or n >= n_max:
            break
        n = 2 * (n - 1) + 1
    if err <= tol:
        return Tabulation(p, g, g_tab, 0.0, err)
    # The peak is narrower than the finest grid: cut it flat, send its excess mass straight on.
    xc = _TRUNCATION_CELLS * 2.0 / (n - 1)
    pc = float(model.pdf_mu(np.array([1.0 - xc]))[0])
    f = max(0.0, _cap_mass(model, xc) - 2.0 * math.pi * pc * xc)
    f = min(f, 1.0 - 1e-9)
    pt = np.where(mu > 1.0 - xc, np.minimum(p, pc), p)
    g_tab = _linear_mean_cosine(mu, pt)
    # transport: σs′(1 − g′) = σs(1 − f)(1 − g′) should equal σs(1 − g)
    err = abs((1.0 - f) * (1.0 - g_tab) - one_minus_g) / one_minus_g
    return Tabulation(pt, g, g_tab, f, err)


def _check_values(p: FloatArray) -> None:
    bad = np.flatnonzero(~np.isfinite(p) | (p < 0))
    if bad.size:
        raise ValueError(f"phase function value {p[bad[0]]!r} at grid index {bad[0]} is not finite and ≥ 0")
    if not np.any(p > 0):
        raise ValueError("phase function is zero everywhere")


def _tabphase_string(values: FloatArray) -> str:
    scale = float(values.max())
    return ", ".join(f"{v:.9g}" for v in (values / scale))


# --------------------------------------------------------------------------------------------
# inputs
# --------------------------------------------------------------------------------------------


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
            model = _as_phase_model(f"media[{name!r}]", phase, name)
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


# --------------------------------------------------------------------------------------------
# scenes
# --------------------------------------------------------------------------------------------


def _obj(vertices: list[tuple[float, float, float]], normals: list[tuple[float, float, float]],
         faces: list[tuple[tuple[int, int], ...]]) -> str:
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in normals]
    lines += ["f " + " ".join(f"{v + 1}//{n + 1}" for v, n in face) for face in faces]
    return "\n".join(lines) + "\n"


class _Mesh:
    """A triangle mesh assembled from rings; each surface part has its own vertices (sharp edges)."""

    def __init__(self, segments: int) -> None:
        self.segments = segments
        self.v: list[tuple[float, float, float]] = []
        self.n: list[tuple[float, float, float]] = []
        self.f: list[tuple[tuple[int, int], ...]] = []

    def _ring(self, r: float, y: float) -> list[int]:
        start = len(self.v)
        for k in range(self.segments):
            a = 2.0 * math.pi * k / self.segments
            self.v.append((r * math.cos(a), y, r * math.sin(a)))
        return list(range(start, start + self.segments))

    def wall(self, r: float, y0: float, y1: float, *, outward: bool) -> None:
        lo, hi = self._ring(r, y0), self._ring(r, y1)
        s = self.segments
        n0 = len(self.n)
        sign = 1.0 if outward else -1.0
        for k in range(s):
            ang = 2.0 * math.pi * k / s
            self.n.append((sign * math.cos(ang), 0.0, sign * math.sin(ang)))
        for k in range(s):
            k1 = (k + 1) % s
            a, b, c, d = (lo[k], n0 + k), (lo[k1], n0 + k1), (hi[k1], n0 + k1), (hi[k], n0 + k)
            # counter-clockwise seen from the side the normal points to
            self.f += [(a, c, b), (a, d, c)] if outward else [(a, b, c), (a, c, d)]

    def annulus(self, r0: float, r1: float, y: float, *, up: bool) -> None:
        """A flat ring (or a disk when r0 = 0) at height y, normal ±y."""
        self.n.append((0.0, 1.0 if up else -1.0, 0.0))
        ni = len(self.n) - 1
        outer = self._ring(r1, y)
        s = self.segments
        if r0 <= 0.0:
            self.v.append((0.0, y, 0.0))
            ci = len(self.v) - 1
            for k in range(s):
                k1 = (k + 1) % s
                tri = ((ci, ni), (outer[k], ni), (outer[k1], ni))
                self.f.append(tri if not up else (tri[0], tri[2], tri[1]))
            return
        inner = self._ring(r0, y)
        for k in range(s):
            k1 = (k + 1) % s
            a, b, c, d = (inner[k], ni), (outer[k], ni), (outer[k1], ni), (inner[k1], ni)
            self.f += [(a, c, b), (a, d, c)] if up else [(a, b, c), (a, c, d)]

    def text(self) -> str:
        return _obj(self.v, self.n, self.f)


@dataclass(frozen=True)
class _Glass:
    """Drinking glass of the ``glass`` scene, mm (the floor is y = y0)."""

    r_out: float = 22.0
    wall: float = 2.0
    base: float = 5.0
    height: float = 64.0
    fill: float = 40.0  # liquid height above the base
    y0: float = -32.0
    segments: int = 192

    @property
    def r_in(self) -> float:
        return self.r_out - self.wall


def _glass_meshes(gl: _Glass) -> dict[str, str]:
    y0, y1 = gl.y0, gl.y0 + gl.height
    yb, yl = gl.y0 + gl.base, gl.y0 + gl.base + gl.fill
    # glass/air surfaces, normals out of the glass: outer wall, foot, rim, inner wall above the liquid
    glass = _Mesh(gl.segments)
    glass.wall(gl.r_out, y0, y1, outward=True)
    glass.annulus(0.0, gl.r_out, y0, up=False)
    glass.annulus(gl.r_in, gl.r_out, y1, up=True)
    glass.wall(gl.r_in, yl, y1, outward=False)
    # glass/liquid contact, normals into the liquid: inner wall below the level and inner bottom
    contact = _Mesh(gl.segments)
    contact.wall(gl.r_in, yb, yl, outward=False)
    contact.annulus(0.0, gl.r_in, yb, up=True)
    # liquid/air surface
    top = _Mesh(gl.segments)
    top.annulus(0.0, gl.r_in, yl, up=True)
    empty = _Mesh(gl.segments)  # the glass without liquid: inner wall and bottom are glass/air
    empty.wall(gl.r_out, y0, y1, outward=True)
    empty.annulus(0.0, gl.r_out, y0, up=False)
    empty.annulus(gl.r_in, gl.r_out, y1, up=True)
    empty.wall(gl.r_in, yb, y1, outward=False)
    empty.annulus(0.0, gl.r_in, yb, up=True)
    return {"glass": glass.text(), "contact": contact.text(), "top": top.text(), "empty": empty.text()}


def _dielectric(int_ior: float, ext_ior: float) -> dict[str, Any]:
    if abs(int_ior - ext_ior) < 1e-9:
        return {"type": "null"}
    return {"type": "dielectric", "int_ior": float(int_ior), "ext_ior": float(ext_ior)}


def _scene_dict(
    mi: Any,
    scene: str,
    *,
    width: int,
    height: int,
    medium: dict[str, Any] | None,
    ior: float,
    max_depth: int,
    spp: int,
    mesh_dir: Path,
    rr_depth: int | None = None,
) -> dict[str, Any]:
    T = mi.ScalarTransform4f

    def rgb(v: float) -> dict[str, Any]:
        return {"type": "rgb", "value": [float(v)] * 3}

    floor_y = {"tank": -22.0, "glass": _Glass().y0, "sphere": None}[scene]
    d: dict[str, Any] = {
        "type": "scene",
        # No Russian roulette: at albedo ≈ 1 a walk needs hundreds of steps to leave a dense liquid, and
        # Mitsuba's 5 % kill per step past rr_depth makes those rare survivors fireflies (10× the variance).
        "integrator": {
            "type": "volpath",
            "max_depth": int(max_depth),
            "rr_depth": int(max_depth if rr_depth is None else rr_depth),
        },
        "sensor": {
            "type": "perspective",
            "fov": 30.0,
            "fov_axis": "smaller",
            "to_world": T().look_at(origin=[0.0, 28.0, 175.0], target=[0.0, 0.0, 0.0], up=[0.0, 1.0, 0.0]),
            "film": {
                "type": "hdrfilm",
                "width": int(width),
                "height": int(height),
                "pixel_format": "rgb",
                "rfilter": {"type": "box"},  # each sample feeds one pixel: pixels stay independent
            },
            "sampler": {"type": "independent", "sample_count": int(spp)},
        },
        # light box behind the object: 10 mm checkerboard, 1.0 / 0.2 radiance
        "lightbox": {
            "type": "rectangle",
            "to_world": T().translate([0.0, 60.0, -80.0]).scale([240.0, 240.0, 1.0]),
            "emitter": {
                "type": "area",
                "radiance": {
                    "type": "checkerboard",
                    "color0": rgb(0.2),
                    "color1": rgb(1.0),
                    "to_uv": T().scale([24.0, 24.0, 1.0]),
                },
            },
        },
        # dim grey surroundings: a random walk that leaves the liquid finds light in every direction
        # (shadow rays cannot cross a dielectric boundary, so this is what keeps dense media quiet)
        "studio": {"type": "constant", "radiance": rgb(0.3)},
        # soft top light
        "toplight": {
            "type": "rectangle",
            "to_world": T().translate([-20.0, 130.0, 60.0]).rotate([1.0, 0.0, 0.0], 90.0).scale([60.0, 60.0, 1.0]),
            "emitter": {"type": "area", "radiance": rgb(6.0)},
        },
    }
    if floor_y is not None:
        d["floor"] = {
            "type": "rectangle",
            "to_world": T().translate([0.0, floor_y, 0.0]).rotate([1.0, 0.0, 0.0], -90.0).scale([400.0, 400.0, 1.0]),
            "bsdf": {"type": "diffuse", "reflectance": rgb(0.45)},
        }
    if scene == "tank":
        if medium is not None:
            d["liquid"] = {
                "type": "cube",
                "to_world": T().rotate([0.0, 1.0, 0.0], 30.0).scale(22.0),
                "bsdf": _dielectric(ior, 1.0),
                "interior": medium,
            }
    elif scene == "sphere":
        if medium is not None:
            d["liquid"] = {
                "type": "sphere",
                "center": [0.0, 0.0, 0.0],
                "radius": 24.0,
                "bsdf": _dielectric(ior, 1.0),
                "interior": medium,
            }
    elif scene == "glass":
        meshes = _glass_meshes(_Glass())
        for name, text in meshes.items():
            (mesh_dir / f"{name}.obj").write_text(text, encoding="ascii")
        obj = lambda name: {"type": "obj", "filename": str(mesh_dir / f"{name}.obj"), "face_normals": False}  # noqa: E731
        if medium is None:
            d["glass"] = {**obj("empty"), "bsdf": _dielectric(GLASS_IOR, 1.0)}
        else:
            d["glass"] = {**obj("glass"), "bsdf": _dielectric(GLASS_IOR, 1.0)}
            # normals point into the liquid: its side is the exterior
            d["contact"] = {**obj("contact"), "bsdf": _dielectric(GLASS_IOR, ior), "exterior": medium}
            d["surface"] = {**obj("top"), "bsdf": _dielectric(ior, 1.0), "interior": medium}
    else:  # pragma: no cover - validated before
        raise ValueError(f"scene = {scene!r}")
    return d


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


# --------------------------------------------------------------------------------------------
# images
# --------------------------------------------------------------------------------------------


def tonemap_srgb(image: NDArray[Any], *, exposure: float = 0.0) -> NDArray[np.uint8]:
    """Linear radiance → 8-bit sRGB: multiply by 2^exposure, clip to [0, 1], sRGB transfer curve."""
    x = np.clip(np.asarray(image, dtype=np.float64) * 2.0 ** float(exposure), 0.0, 1.0)
    x = np.nan_to_num(x, nan=0.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    return np.asarray(np.round(s * 255.0), dtype=np.uint8)


def encode_png(image: NDArray[Any], *, exposure: float = 0.0, text: Mapping[str, str] | None = None) -> bytes:
    """PNG bytes of a linear HxWx3 image (sRGB tone-mapped), with optional text chunks; deterministic."""
    from PIL import Image
    from PIL.PngImagePlugin import PngInfo

    arr = tonemap_srgb(image, exposure=exposure)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"image must be HxWx3, got shape {arr.shape}")
    info = PngInfo()
    for k, v in (text or {}).items():
        info.add_text(str(k), str(v))
    buf = io.BytesIO()
    Image.fromarray(arr, mode="RGB").save(buf, format="PNG", pnginfo=info, optimize=False, compress_level=6)
    return buf.getvalue()


# --------------------------------------------------------------------------------------------
# concentration
# --------------------------------------------------------------------------------------------

#: keys of a measurement's conditions that give the dilution factor D (sample volume / liquid volume ≥ 1)
DILUTION_KEYS: tuple[str, ...] = ("dilution", "dilution_factor")
#: keys that give the liquid's volume fraction in the measured sample (0 < c ≤ 1, D = 1 / c)
FRACTION_KEYS: tuple[str, ...] = ("volume_fraction", "concentration")


def parse_dilution(value: Any, *, name: str = "dilution") -> float:
    """A dilution factor D ≥ 1 from a number (400), a ratio string ``"1:400"`` or a fraction ``"1/400"``.

    ``"1:400"`` is read as the laboratory's dilution ratio, one part of liquid in 400 parts of sample
    (D = 400), not one part in 401.  D multiplies the measured σt, σs to give the liquid's own.
    """
    if isinstance(value, bool):
        raise ValueError(f"{name} = {value!r} is not a dilution factor")
    if isinstance(value, str):
        text = value.strip().replace(" ", "")
        m = re.fullmatch(r"([0-9.eE+-]+)[:/]([0-9.eE+-]+)", text)
        try:
            d = float(m.group(2)) / float(m.group(1)) if m else float(text)
        except (ValueError, ZeroDivisionError):
            raise ValueError(f"{name} = {value!r} is neither a number nor a ratio such as '1:400'") from None
    else:
        d = finite_number(name, value, "dilution factor")
    if not math.isfinite(d) or d < 1.0:
        raise ValueError(f"{name} = {value!r} must be a dilution factor ≥ 1 (1: undiluted, 400: one part in 400)")
    return d


def concentration_from_conditions(conditions: Any) -> float | None:
    """How much stronger the liquid is than its measured sample, from the measurement conditions.

    ``conditions``: a mapping or an object with ``dilution`` / ``dilution_factor`` (see
    :func:`parse_dilution`) or ``volume_fraction`` / ``concentration`` (the liquid's volume fraction in
    the sample, 0 < c ≤ 1).  Returns the factor D ≥ 1 that turns the measured σt, σs into the liquid's,
    or None when the conditions say nothing about dilution.  Coefficients scale linearly with the number
    of particles: D assumes single-particle optics do not change with concentration (no dependent scattering).
    """
    if conditions is None:
        return None

    def get(key: str) -> Any:
        if isinstance(conditions, Mapping):
            return conditions.get(key)
        return getattr(conditions, key, None)

    for key in DILUTION_KEYS:
        v = get(key)
        if v is not None:
            return parse_dilution(v, name=f"conditions.{key}")
    for key in FRACTION_KEYS:
        v = get(key)
        if v is None:
            continue
        try:
            c = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"conditions.{key} = {v!r} is not a number") from None
        if not (math.isfinite(c) and 0.0 < c <= 1.0):
            raise ValueError(f"conditions.{key} = {v!r} must be a volume fraction in (0, 1]")
        return 1.0 / c
    return None


# --------------------------------------------------------------------------------------------
# denoising
# --------------------------------------------------------------------------------------------

#: Mitsuba ``aov`` channels the denoiser is given: surface albedo and shading normal of the first hit
_AOVS = "albedo:albedo,nn:sh_normal"
#: samples per pixel of the albedo/normal render (antialiased guides; OIDN prefilters what noise is left)
AOV_SAMPLES = 16


def denoiser_available() -> bool:
    """Whether Intel Open Image Denoise (PyPI's ``pyoidn``) can be imported."""
    import importlib.util

    return importlib.util.find_spec("pyoidn") is not None


def guide_buffers(aov: NDArray[Any]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Albedo and normal guides for the denoiser from Mitsuba's ``aov`` output (HxWx6: albedo, normal).

    A delta surface (the glass, the liquid's surface), an emitter and the background have no diffuse
    albedo: there the albedo guide is 1 and the normal guide 0 — the colour seen there is light through or
    from it, with no surface texture to keep, as Open Image Denoise asks for such pixels (measured on the
    sphere scene: a little closer to the converged image than the glass's own normals).  Normals are
    world-space, in [−1, 1].
    """
    a = np.asarray(aov, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] < 6:
        raise ValueError(f"aov image must be HxWx6 (albedo, normal), got shape {a.shape}")
    albedo = np.clip(np.nan_to_num(a[..., 0:3]), 0.0, 1.0)
    blank = albedo.max(axis=2) <= 1e-6
    albedo[blank] = 1.0
    normal = np.clip(np.nan_to_num(a[..., 3:6]), -1.0, 1.0)
    normal[blank] = 0.0
    return albedo.astype(np.float32), normal.astype(np.float32)


def denoise_image(
    image: NDArray[Any], *, albedo: NDArray[Any] | None = None, normal: NDArray[Any] | None = None
) -> NDArray[np.float32]:
    """Denoise a linear HDR HxWx3 image with Open Image Denoise's ``RT`` filter (high quality).

    ``albedo`` (in [0, 1]) and ``normal`` (in [−1, 1]) guide it; a normal needs an albedo.  Values are
    radiance (the light box's bright squares are 1) and stay so: the filter runs in HDR mode.  The result
    is finite and ≥ 0.
    """
    import pyoidn

    color = np.ascontiguousarray(np.asarray(image, dtype=np.float32))
    if color.ndim != 3 or color.shape[2] != 3:
        raise ValueError(f"image must be HxWx3, got shape {color.shape}")
    if not np.all(np.isfinite(color)) or color.min() < 0:
        raise ValueError("image must be finite and ≥ 0 to be denoised")
    if normal is not None and albedo is None:
        raise ValueError("a normal guide needs an albedo guide (Open Image Denoise's rule)")
    guides = {}
    for name, g in (("albedo", albedo), ("normal", normal)):
        if g is not None:
            arr = np.ascontiguousarray(np.asarray(g, dtype=np.float32))
            if arr.shape != color.shape:
                raise ValueError(f"{name} guide has shape {arr.shape}, the image {color.shape}")
            guides[name] = arr
    out = pyoidn.denoise(color, guides.get("albedo"), guides.get("normal"), hdr=True, quality="high")
    out = np.nan_to_num(np.asarray(out, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    return np.maximum(out, 0.0)


# --------------------------------------------------------------------------------------------
# rendering
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RenderOutput:
    """A rendered preview."""

    image: NDArray[np.float32]  #: HxWx3 linear radiance, as rendered (noisy; the light box's bright squares are 1)
    png: bytes  #: sRGB 8-bit PNG of the preview: the denoised image when there is one, else ``image``
    rel_noise: float | None  #: the chosen noise metric (None with a single pass)
    noise_metric: str
    mean_rel_noise: float | None  #: relative standard error of the image mean
    pixel_rel_noise: float | None  #: rms pixel standard error / image mean
    samples: int  #: samples per pixel used
    passes: int
    seconds: float
    renderer: str
    scene: str
    groups: tuple[PhaseGroup, ...]
    notes: tuple[str, ...]
    converged: bool | None  #: target_rel_noise reached (None without a target)
    history: tuple[tuple[int, float], ...]  #: (samples, rel_noise) after each check
    variant: str = ""  #: Mitsuba variant that rendered it (``llvm_ad_rgb`` or ``scalar_rgb``)
    denoised: NDArray[np.float32] | None = None  #: HxWx3 linear, Open Image Denoise applied (None: not denoised)
    png_noisy: bytes = b""  #: sRGB PNG of ``image`` (the same bytes as ``png`` when not denoised)
    denoise_seconds: float | None = None  #: guide render + denoiser, wall s (included in ``seconds``)
    concentration: float = 1.0  #: factor applied to the given σt, σs (concentration × density_scale)

    @property
    def preview(self) -> NDArray[np.float32]:
        """The image to show: denoised when available."""
        return self.image if self.denoised is None else self.denoised


#: half the smallest extent of each scene's liquid, mm
SCENE_RADIUS_MM: dict[str, float] = {"tank": 22.0, "sphere": 24.0, "glass": 20.0}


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


def _pass_seed(seed: int, k: int) -> int:
    # the same seeds for every group: common random numbers keep the channels' noise correlated (less chroma noise)
    return int(np.random.SeedSequence([int(seed), int(k)]).generate_state(1, dtype=np.uint32)[0])


def _check_int(name: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name} = {value!r} must be an integer")
    if not lo <= int(value) <= hi:
        raise ValueError(f"{name} = {value!r} must lie in [{lo}, {hi}]")
    return int(value)


@dataclass
class _Accumulator:
    """Running per-pixel sums over passes (float64): mean and pass-to-pass variance."""

    shape: tuple[int, int]
    n: int = 0
    s1: FloatArray = field(init=False)
    s2: FloatArray = field(init=False)
    t2: FloatArray = field(init=False)  # squares of the per-pixel channel sum (channels are correlated)

    def __post_init__(self) -> None:
        h, w = self.shape
        self.s1 = np.zeros((h, w, 3))
        self.s2 = np.zeros((h, w, 3))
        self.t2 = np.zeros((h, w))
        self._tsum = np.zeros((h, w))

    def add(self, img: FloatArray) -> None:
        self.n += 1
        self.s1 += img
        self.s2 += img * img
        t = img.sum(axis=2)
        self._tsum += t
        self.t2 += t * t

    def mean(self) -> FloatArray:
        return self.s1 / max(self.n, 1)

    def noise(self) -> tuple[float | None, float | None]:
        """(relative SE of the image mean, rms pixel SE / image mean); None with fewer than 2 passes."""
        k = self.n
        if k < 2:
            return None, None
        m = self.mean()
        mu = float(m.mean())
        if mu <= 0:
            return 0.0, 0.0
        var_px = np.maximum(self.s2 - k * m * m, 0.0) / (k - 1) / k  # variance of each pixel's mean
        tm = self._tsum / k
        var_t = np.maximum(self.t2 - k * tm * tm, 0.0) / (k - 1) / k
        npx = m.shape[0] * m.shape[1]
        se_mean = math.sqrt(float(var_t.sum())) / (3.0 * npx)
        se_pix = math.sqrt(float(var_px.mean()))
        return se_mean / mu, se_pix / mu


def render_preview(
    media: Mapping[Any, Any],
    *,
    scene: Literal["tank", "sphere", "glass"] | str = "tank",
    width: int = 512,
    height: int = 512,
    samples: int = 64,
    seed: int = 0,
    target_rel_noise: float | None = None,
    max_samples: int | None = None,
    noise_metric: Literal["pixel", "mean"] = "pixel",
    ior: float = 1.33,
    density_scale: float = 1.0,
    exposure: float = 0.0,
    max_depth: int = 1024,
    rr_depth: int | None = None,
    phase_tolerance: float = 1e-3,
    channel_grouping: Literal["identical", "phase"] = "identical",
    time_budget_s: float | None = None,
    concentration: float | None = None,
    conditions: Any = None,
    denoise: bool | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> RenderOutput:
    """Render a preview of a homogeneous medium with its per-channel phase functions.

    ``media``: channel (``"R"``, ``"G"``, ``"B"`` or ``schemas.Channel``) → (phase, σt, σs) with σ in mm⁻¹
    and phase a model of :mod:`phasecat.pipelines.phase`, a ``schemas.PhaseFunctionTable`` or a mapping with
    ``theta``/``values``; all three channels are required.  ``samples``: samples per pixel, taken in
    passes of equal size (at most 8), so the number used may be rounded to a multiple of the pass count.
    ``target_rel_noise``: keep adding passes until the ``noise_metric`` reaches it or ``max_samples``
    (default 64 × ``samples``, at most 65 536) is spent.  ``ior``: refractive index of the liquid.
    ``density_scale`` multiplies σt and σs (a concentrated or diluted preview).  ``exposure``: EV for the
    PNG only.  ``max_depth``: longest path.  ``rr_depth``: path length from which Mitsuba's Russian
    roulette starts (default: never; see the integrator's comment).  ``phase_tolerance``: see
    :func:`tabulate_phase`.  ``channel_grouping``: which channels share a render (see :func:`_group`).
    ``time_budget_s``: start no new pass after this many seconds (at least one pass is rendered); the
    result says how many samples it got (a worker's answer to its time limit, not a failure).

    ``concentration``: how much stronger the rendered liquid is than the sample whose σt, σs are given —
    the measurement's dilution factor, to see the undiluted liquid (σt, σs × concentration × density_scale).
    When None it comes from ``conditions`` (the measurement conditions, a mapping or object; see
    :func:`concentration_from_conditions`), else 1.  ``denoise``: also denoise with Open Image Denoise
    guided by an albedo/normal render (:data:`AOV_SAMPLES` spp); None: when ``pyoidn`` is installed.
    Both images are kept (``image`` noisy, ``denoised``).  ``progress(stage, done, total)`` is called
    after every pass (``"render"``, samples per pixel so far and planned) and around denoising
    (``"denoise"``, 0 or 1 of 1).
    """
    t0 = time.perf_counter()
    if scene not in SCENES:
        raise ValueError(f"scene = {scene!r} is not one of {list(SCENES)}")
    width = _check_int("width", width, 1, 8192)
    height = _check_int("height", height, 1, 8192)
    samples = _check_int("samples", samples, 1, 1 << 20)
    seed = _check_int("seed", seed, 0, 2**63 - 1)
    max_depth = _check_int("max_depth", max_depth, 1, 100_000)
    if rr_depth is not None:
        rr_depth = _check_int("rr_depth", rr_depth, 1, 100_000)
    if channel_grouping not in ("identical", "phase"):
        raise ValueError(f"channel_grouping = {channel_grouping!r} must be 'identical' or 'phase'")
    if noise_metric not in ("pixel", "mean"):
        raise ValueError(f"noise_metric = {noise_metric!r} must be 'pixel' or 'mean'")
    if target_rel_noise is not None:
        tr = float(target_rel_noise)
        if not (math.isfinite(tr) and tr > 0):
            raise ValueError(f"target_rel_noise = {target_rel_noise!r} must be a positive number")
    cap = min(64 * samples, 65536) if max_samples is None else _check_int("max_samples", max_samples, 1, 1 << 24)
    for nm, v in (("ior", ior), ("density_scale", density_scale)):
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ValueError(f"{nm} = {v!r} must be a positive number")
    if time_budget_s is not None and not (isinstance(time_budget_s, int | float) and time_budget_s > 0):
        raise ValueError(f"time_budget_s = {time_budget_s!r} must be a positive number of seconds")
    if not math.isfinite(float(exposure)):
        raise ValueError(f"exposure = {exposure!r} must be finite")
    notes: list[str] = []
    if concentration is None:
        concentration = concentration_from_conditions(conditions)
        if concentration is not None and concentration != 1.0:
            notes.append(
                f"σt, σs × {concentration:g}: the liquid at its own concentration (measured diluted 1:{concentration:g})"
            )
    elif isinstance(concentration, bool) or not isinstance(concentration, int | float) or not (
        math.isfinite(concentration) and concentration > 0
    ):
        raise ValueError(f"concentration = {concentration!r} must be a positive number (the dilution factor)")
    conc = 1.0 if concentration is None else float(concentration)
    if denoise is None:
        denoise = denoiser_available()
        if not denoise:
            notes.append("pyoidn is not installed: the preview is not denoised")
    elif denoise and not denoiser_available():
        raise ValueError("denoise = True needs Intel Open Image Denoise: pip install pyoidn")

    channels = _parse_media(media, float(density_scale) * conc, phase_tolerance)
    groups, group_notes = _group(channels, channel_grouping)
    notes += group_notes
    notes += _depth_warnings(channels, SCENE_RADIUS_MM[scene], max_depth)
    mi = _mi()
    notes += variant_notes()

    passes0 = min(8, samples)
    spp_pass = max(1, round(samples / passes0))
    if passes0 * spp_pass != samples:
        notes.append(f"samples {samples} rounded to {passes0} passes × {spp_pass} = {passes0 * spp_pass} per pixel")

    scenes = []
    infos = []
    aov_scene: Any = None
    with tempfile.TemporaryDirectory(prefix="phasecat-render-") as tmp:
        for grp in groups:
            tab = next((c.tab for c in grp if c.tab is not None), None)
            f = tab.truncated_fraction if tab is not None else 0.0
            if f > 0:
                # delta-M: the cut peak's mass goes on unscattered
                grp = [_Channel(c.name, c.sigma_t - c.sigma_s * f, c.sigma_s * (1 - f), c.tab) if c.tab else c for c in grp]
                notes.append(
                    f"forward peak of {', '.join(c.name for c in grp)} is narrower than a {tab.n}-point "  # type: ignore[union-attr]
                    f"tabphase grid: its {f:.3g} of the scattering treated as unscattered (σs(1 − g) kept)"
                )
            medium, st, ss = _medium_dict(grp, None if tab is None else tab.values)
            d = _scene_dict(
                mi, scene, width=width, height=height, medium=medium, ior=float(ior),
                max_depth=max_depth, spp=spp_pass, mesh_dir=Path(tmp), rr_depth=rr_depth,
            )
            scenes.append(mi.load_dict(d))
            if denoise and aov_scene is None:
                # the guides see surfaces only: any group's scene gives the same albedo and normals
                aov_scene = mi.load_dict({**d, "integrator": {"type": "aov", "aovs": _AOVS}})
            infos.append(
                PhaseGroup(
                    channels=tuple(c.name for c in grp),
                    table_points=0 if tab is None else tab.n,
                    g=float("nan") if tab is None else tab.g_model,
                    g_table=float("nan") if tab is None else tab.g_table,
                    truncated_fraction=f,
                    transport_error=0.0 if tab is None else tab.transport_error,
                    sigma_t=st,
                    sigma_s=ss,
                )
            )

    plane_of = {}
    for gi, grp_info in enumerate(infos):
        for name in grp_info.channels:
            plane_of[CHANNELS.index(name)] = gi
    acc = _Accumulator((height, width))
    history: list[tuple[int, float]] = []

    def run_pass(k: int) -> None:
        img = np.empty((height, width, 3))
        seedk = _pass_seed(seed, k)
        rendered: dict[int, FloatArray] = {}
        for gi, sc in enumerate(scenes):
            rendered[gi] = np.asarray(mi.render(sc, seed=seedk, spp=spp_pass), dtype=np.float64)[..., :3]
        for c in range(3):
            img[..., c] = rendered[plane_of[c]][..., c]
        if not np.all(np.isfinite(img)):
            raise RuntimeError("the renderer returned non-finite pixel values")
        acc.add(img)
        if progress is not None:
            progress("render", (k + 1) * spp_pass, max(planned, (k + 1) * spp_pass))

    def metric() -> float | None:
        m, p = acc.noise()
        return m if noise_metric == "mean" else p

    def out_of_time() -> bool:
        return time_budget_s is not None and k >= 1 and time.perf_counter() - t0 > float(time_budget_s)

    k = 0
    planned = passes0 * spp_pass
    for _ in range(passes0):
        if out_of_time():
            notes.append(f"time budget {time_budget_s:g} s spent after {k * spp_pass} of {passes0 * spp_pass} samples")
            break
        run_pass(k)
        k += 1
    converged: bool | None = None
    cur = metric()
    if cur is not None:
        history.append((k * spp_pass, cur))
    if target_rel_noise is not None:
        tr = float(target_rel_noise)
        max_passes = max(passes0, cap // spp_pass)
        timed_out = False
        while cur is not None and (cur > tr or k < MIN_ADAPTIVE_PASSES) and k < max_passes and not timed_out:
            # noise ∝ 1/√passes: aim a little past the prediction, at most doubling per step
            need = max(math.ceil(k * (cur / tr) ** 2 * 1.1), MIN_ADAPTIVE_PASSES)
            batch = max(1, min(need - k, k, max_passes - k))
            planned = (k + batch) * spp_pass
            for _ in range(batch):
                if out_of_time():
                    timed_out = True
                    break
                run_pass(k)
                k += 1
            cur = metric()
            assert cur is not None
            history.append((k * spp_pass, cur))
            planned = k * spp_pass
        converged = cur is not None and cur <= tr
        if cur is None:
            notes.append("a single pass gives no noise estimate: target_rel_noise not checked")
        elif not converged and timed_out:
            notes.append(f"time budget {time_budget_s:g} s spent at rel_noise {cur:.3g} > target {tr:.3g}")
        elif not converged:
            notes.append(f"max_samples = {cap} reached at rel_noise {cur:.3g} > target {tr:.3g}")

    image = acc.mean().astype(np.float32)
    mean_noise, pixel_noise = acc.noise()
    renderer = renderer_name(max_depth, rr_depth)
    denoised: NDArray[np.float32] | None = None
    denoise_s: float | None = None
    if denoise:
        if progress is not None:
            progress("denoise", 0, 1)
        td = time.perf_counter()
        aov = np.asarray(mi.render(aov_scene, seed=_pass_seed(seed, 1 << 20), spp=AOV_SAMPLES), dtype=np.float64)
        albedo, normal = guide_buffers(aov[..., -6:])
        denoised = denoise_image(np.maximum(image, 0.0), albedo=albedo, normal=normal)
        if len(infos) == 1 and len(infos[0].channels) == 3:
            # one grey render: the filter's small chroma shifts are artefacts, keep the image grey
            denoised[...] = denoised.mean(axis=2, keepdims=True)
        denoise_s = time.perf_counter() - td
        notes.append("denoised with Intel Open Image Denoise (albedo and normal guides); the noise figures are the "
                     "noisy image's, which the result keeps")
        if progress is not None:
            progress("denoise", 1, 1)
    text = {
        "Software": renderer,
        "Description": json.dumps(
            {
                "scene": scene,
                "samples": k * spp_pass,
                "rel_noise": None if metric() is None else round(float(metric() or 0.0), 6),
                "noise_metric": noise_metric,
                "channels": {
                    c.name: {"sigma_t": c.sigma_t, "sigma_s": c.sigma_s} for c in channels
                },
                "groups": [list(g.channels) for g in infos],
                "variant": mi.variant(),
                "concentration": conc * float(density_scale),
                "denoised": denoised is not None,
            },
            sort_keys=True,
        ),
    }
    png_noisy = encode_png(image, exposure=exposure, text=text)
    png = png_noisy if denoised is None else encode_png(denoised, exposure=exposure, text=text)
    return RenderOutput(
        image=image,
        png=png,
        rel_noise=metric(),
        noise_metric=noise_metric,
        mean_rel_noise=mean_noise,
        pixel_rel_noise=pixel_noise,
        samples=k * spp_pass,
        passes=k,
        seconds=time.perf_counter() - t0,
        renderer=renderer,
        scene=scene,
        groups=tuple(infos),
        notes=tuple(notes),
        converged=converged,
        history=tuple(history),
        variant=str(mi.variant()),
        denoised=denoised,
        png_noisy=png_noisy,
        denoise_seconds=denoise_s,
        concentration=conc * float(density_scale),
    )


def render_backdrop(
    scene: Literal["tank", "sphere", "glass"] | str = "tank",
    *,
    width: int = 256,
    height: int = 256,
    samples: int = 64,
    seed: int = 0,
    max_depth: int = 1024,
) -> NDArray[np.float32]:
    """The scene without the liquid (the ``glass`` scene keeps its empty glass): linear HxWx3."""
    if scene not in SCENES:
        raise ValueError(f"scene = {scene!r} is not one of {list(SCENES)}")
    mi = _mi()
    with tempfile.TemporaryDirectory(prefix="phasecat-render-") as tmp:
        d = _scene_dict(
            mi, scene, width=_check_int("width", width, 1, 8192), height=_check_int("height", height, 1, 8192),
            medium=None, ior=1.0, max_depth=max_depth, spp=samples, mesh_dir=Path(tmp),
        )
        sc = mi.load_dict(d)
    img = np.asarray(mi.render(sc, seed=_pass_seed(seed, 0), spp=_check_int("samples", samples, 1, 1 << 20)))
    return np.asarray(img[..., :3], dtype=np.float32)
