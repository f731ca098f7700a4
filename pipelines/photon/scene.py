"""Scene description of the photon tracer: medium per channel, boundaries, beam, tank, screen bins.

Units: lengths in mm, coefficients in mm⁻¹, phase functions in sr⁻¹ with ∫ p dω = 1.
Geometry (docs/physics.md §1): the beam enters the top surface z = 0 at the origin travelling +z; the
screen is the bottom surface z = L; r is the distance from the beam axis on the screen.

Everything is validated here, before any kernel is built or launched: an invalid scene raises
``ValueError`` naming the field and the bad value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from .._validation import finite_number
from ..phase import CHANNELS, HenyeyGreenstein, PhaseModel, TwoLobeHG, coerce_phase

__all__ = [
    "DEFAULT_TABLE_N",
    "Beam",
    "Medium",
    "SlabScene",
    "Tank",
    "phase_kind",
    "phase_table_one_minus_mu",
]

BeamProfile = Literal["pencil", "tophat", "gaussian"]
TankShape = Literal["slab", "cylinder", "box"]

#: Entries of the inverse-CDF table used to sample tabulated / Mie phase functions.  Linear
#: interpolation in u of 1 − μ: with 16385 entries the sampled mean cosine of a tabulated HG(0.99)
#: is within 3e-7 of the model's (4e-6 with 4097 entries).
DEFAULT_TABLE_N = 16385


_num = finite_number


def _as_phase(phase: Any, channel: str) -> PhaseModel:
    model = coerce_phase(phase, channel, name=f"phase for channel {channel}")
    if not callable(getattr(model, "sampling_table", None)):
        raise ValueError(f"phase for channel {channel} = {phase!r} has no sampling_table: the tracer samples μ from it")
    return model


def phase_kind(phase: PhaseModel) -> int:
    """Kernel phase switch: 0 Henyey–Greenstein, 1 two-lobe HG, 2 inverse-CDF table."""
    if isinstance(phase, HenyeyGreenstein):
        return 0
    if isinstance(phase, TwoLobeHG):
        return 1
    return 2


def phase_table_one_minus_mu(phase: PhaseModel, n: int = DEFAULT_TABLE_N) -> np.ndarray:
    """Inverse CDF as 1 − μ at u = linspace(0, 1, n), float64, decreasing from 2 to 0.

    Sampling 1 − μ instead of μ keeps the digits of a forward peak in the float32 kernel.
    Refuses a table that is empty, not finite, or not monotone.
    """
    mu = np.asarray(phase.sampling_table(n), dtype=np.float64)
    if mu.ndim != 1 or mu.size < 2:
        raise ValueError(f"phase {getattr(phase, 'name', phase)!r}: sampling table is empty")
    if not np.all(np.isfinite(mu)):
        raise ValueError(f"phase {getattr(phase, 'name', phase)!r}: sampling table has non-finite values")
    if np.any(np.diff(mu) < 0) or mu[0] < -1 - 1e-12 or mu[-1] > 1 + 1e-12:
        raise ValueError(f"phase {getattr(phase, 'name', phase)!r}: sampling table must increase within [-1, 1]")
    return np.clip(1.0 - mu, 0.0, 2.0)


@dataclass(frozen=True)
class Medium:
    """Optical properties of the liquid in one colour channel.

    ``sigma_t`` ≥ 0 and 0 ≤ ``sigma_s`` ≤ ``sigma_t`` in mm⁻¹ (σa = σt − σs); ``phase`` is a phase
    model or a spec ("hg:0.9", "2hg:w,g1,g2", "table:FILE", "mie:…").
    """

    channel: str
    sigma_t: float
    sigma_s: float
    phase: Any

    def __post_init__(self) -> None:
        ch = str(self.channel)
        if ch not in CHANNELS:
            raise ValueError(f"channel = {self.channel!r} must be one of 'R', 'G', 'B'")
        st = _num(f"sigma_t[{ch}]", self.sigma_t, "mm⁻¹")
        ss = _num(f"sigma_s[{ch}]", self.sigma_s, "mm⁻¹")
        if st < 0:
            raise ValueError(f"sigma_t[{ch}] = {self.sigma_t!r} must be ≥ 0 (mm⁻¹)")
        if ss < 0:
            raise ValueError(f"sigma_s[{ch}] = {self.sigma_s!r} must be ≥ 0 (mm⁻¹)")
        if ss > st * (1.0 + 1e-12):
            raise ValueError(f"sigma_s[{ch}] = {self.sigma_s!r} mm⁻¹ exceeds sigma_t = {self.sigma_t!r} mm⁻¹ "
                             "(albedo > 1 is unphysical)")
        object.__setattr__(self, "channel", ch)
        object.__setattr__(self, "sigma_t", st)
        object.__setattr__(self, "sigma_s", min(ss, st))
        object.__setattr__(self, "phase", _as_phase(self.phase, ch))

    @property
    def albedo(self) -> float:
        return self.sigma_s / self.sigma_t if self.sigma_t > 0 else 0.0

    def key(self) -> tuple[Any, ...]:
        """Identity of the transport problem: channels with equal keys are simulated once."""
        spec = self.phase.spec() if callable(getattr(self.phase, "spec", None)) else f"id:{id(self.phase)}"
        return (self.sigma_t, self.sigma_s, spec)


@dataclass(frozen=True)
class Beam:
    """Normal-incidence beam: a pencil, a uniform disc (top-hat) of ``radius_mm``, or a Gaussian
    with 1/e² intensity radius ``radius_mm`` (I ∝ exp(−2 r²/radius²))."""

    profile: BeamProfile = "pencil"
    radius_mm: float = 0.0

    def __post_init__(self) -> None:
        if self.profile not in ("pencil", "tophat", "gaussian"):
            raise ValueError(f"beam profile = {self.profile!r} must be 'pencil', 'tophat' or 'gaussian'")
        r = _num("beam_radius_mm", self.radius_mm, "mm")
        if r < 0:
            raise ValueError(f"beam_radius_mm = {self.radius_mm!r} must be ≥ 0 (mm)")
        if self.profile != "pencil" and r == 0:
            raise ValueError(f"beam profile {self.profile!r} needs beam_radius_mm > 0")
        object.__setattr__(self, "radius_mm", r if self.profile != "pencil" else 0.0)

    @property
    def code(self) -> int:
        return {"pencil": 0, "tophat": 1, "gaussian": 2}[self.profile]


@dataclass(frozen=True)
class Tank:
    """Lateral walls of the tank, which absorb every photon that reaches them.

    ``slab``: laterally infinite; ``cylinder``: radius ``radius_mm`` about the beam axis;
    ``box``: |x| ≤ ``half_width_mm``, |y| ≤ ``half_width_mm`` (or ``half_width_y_mm``).
    """

    shape: TankShape = "slab"
    radius_mm: float | None = None
    half_width_mm: float | None = None
    half_width_y_mm: float | None = None

    def __post_init__(self) -> None:
        if self.shape not in ("slab", "cylinder", "box"):
            raise ValueError(f"tank shape = {self.shape!r} must be 'slab', 'cylinder' or 'box'")
        if self.shape == "cylinder":
            if self.radius_mm is None or _num("tank radius_mm", self.radius_mm, "mm") <= 0:
                raise ValueError(f"cylinder tank needs radius_mm > 0, got {self.radius_mm!r}")
        if self.shape == "box":
            if self.half_width_mm is None or _num("tank half_width_mm", self.half_width_mm, "mm") <= 0:
                raise ValueError(f"box tank needs half_width_mm > 0, got {self.half_width_mm!r}")
            if self.half_width_y_mm is not None and _num("tank half_width_y_mm", self.half_width_y_mm, "mm") <= 0:
                raise ValueError(f"tank half_width_y_mm = {self.half_width_y_mm!r} must be > 0")

    @property
    def code(self) -> int:
        return {"slab": 0, "cylinder": 1, "box": 2}[self.shape]

    def extents(self) -> tuple[float, float]:
        """(a, b) kernel parameters: cylinder radius, or box half-widths in x and y (mm)."""
        if self.shape == "cylinder":
            return float(self.radius_mm or 0.0), 0.0
        if self.shape == "box":
            a = float(self.half_width_mm or 0.0)
            return a, float(self.half_width_y_mm if self.half_width_y_mm is not None else a)
        return 0.0, 0.0

    def inner_radius(self) -> float:
        """Largest radius about the axis that lies inside the walls (inf for a slab)."""
        if self.shape == "slab":
            return math.inf
        a, b = self.extents()
        return a if self.shape == "cylinder" else min(a, b)


@dataclass(frozen=True)
class SlabScene:
    """A liquid layer of depth ``depth_mm`` between two surfaces, per-channel media.

    Refractive indices: ``n_above`` (outside the top), ``n_medium`` (the liquid), ``n_below``
    (outside the bottom: the screen side).  The radial tally bins the bottom surface from 0 to
    ``r_max_mm`` in ``bins`` equal annuli (default r_max: 2·L, at least 10 beam radii).
    """

    depth_mm: float
    media: tuple[Medium, ...]
    n_above: float = 1.0
    n_medium: float = 1.0
    n_below: float = 1.0
    beam: Beam = field(default_factory=Beam)
    tank: Tank = field(default_factory=Tank)
    r_max_mm: float | None = None
    bins: int = 100
    #: Optional screen response T per screen hit, sampled uniformly in the incidence cosine from
    #: 0 (grazing) to 1 (normal): the radial tally then holds what the camera sees (None: T = 1).
    screen_response: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        L = _num("depth_mm", self.depth_mm, "mm")
        if L <= 0:
            raise ValueError(f"depth_mm = {self.depth_mm!r} must be > 0 (mm)")
        object.__setattr__(self, "depth_mm", L)
        media = tuple(self.media)
        if not media:
            raise ValueError("media is empty: give at least one channel")
        for m in media:
            if not isinstance(m, Medium):
                raise ValueError(f"media entries must be Medium, got {type(m).__name__}")
        chans = [m.channel for m in media]
        if len(set(chans)) != len(chans):
            raise ValueError(f"media lists a channel twice: {chans}")
        object.__setattr__(self, "media", media)
        for nm in ("n_above", "n_medium", "n_below"):
            v = _num(nm, getattr(self, nm), "refractive index")
            if v < 1.0 or v > 4.0:
                raise ValueError(f"{nm} = {getattr(self, nm)!r} must lie in [1, 4]")
            object.__setattr__(self, nm, v)
        if isinstance(self.bins, bool) or not isinstance(self.bins, int | np.integer) or not 1 <= int(self.bins) <= 100_000:
            raise ValueError(f"bins = {self.bins!r} must be an integer in [1, 100000]")
        object.__setattr__(self, "bins", int(self.bins))
        if self.r_max_mm is None:
            object.__setattr__(self, "r_max_mm", max(2.0 * L, 10.0 * self.beam.radius_mm))
        r_max = _num("r_max_mm", self.r_max_mm, "mm")
        if r_max <= 0:
            raise ValueError(f"r_max_mm = {self.r_max_mm!r} must be > 0 (mm)")
        object.__setattr__(self, "r_max_mm", r_max)
        if self.screen_response is not None:
            sw = tuple(float(v) for v in self.screen_response)
            if len(sw) < 2 or not all(math.isfinite(v) and v >= 0 for v in sw):
                raise ValueError("screen_response must hold ≥ 2 finite values ≥ 0 (uniform in cos θ from 0 to 1)")
            object.__setattr__(self, "screen_response", sw)
        if self.beam.profile != "pencil":
            reach = self.beam.radius_mm * (1.0 if self.beam.profile == "tophat" else 3.0)
            if reach >= self.tank.inner_radius():
                raise ValueError(f"beam radius {self.beam.radius_mm!r} mm does not fit inside the tank walls")

    @property
    def matched(self) -> bool:
        return self.n_above == self.n_medium == self.n_below

    @property
    def specular_reflectance(self) -> float:
        """Fresnel reflectance of the top surface at normal incidence (deterministic)."""
        r = (self.n_above - self.n_medium) / (self.n_above + self.n_medium)
        return r * r

    @property
    def r_edges_mm(self) -> np.ndarray:
        return np.linspace(0.0, float(self.r_max_mm or 0.0), self.bins + 1)

    def medium(self, channel: str) -> Medium:
        for m in self.media:
            if m.channel == channel:
                return m
        raise KeyError(f"scene has no channel {channel!r}")

    @classmethod
    def uniform(cls, *, depth_mm: float, sigma_t: float | dict[str, float], sigma_s: float | dict[str, float],
                phase: Any, channels: tuple[str, ...] = CHANNELS, **kwargs: Any) -> SlabScene:
        """Convenience: one value (or a channel → value mapping) for σt, σs and the phase."""

        def pick(v: Any, c: str) -> Any:
            return v[c] if isinstance(v, dict) else v

        media = tuple(Medium(c, pick(sigma_t, c), pick(sigma_s, c), pick(phase, c)) for c in channels)
        return cls(depth_mm=depth_mm, media=media, **kwargs)

    @classmethod
    def from_request(cls, request: Any) -> SlabScene:
        """Build from a ``schemas.SimulationRequest``."""
        tank = Tank(shape=request.tank.shape, radius_mm=request.tank.radius_mm,
                    half_width_mm=request.tank.half_width_mm)
        beam = Beam(profile=request.beam_profile if request.beam_radius_mm > 0 else "pencil",
                    radius_mm=request.beam_radius_mm)
        media = tuple(Medium(str(c.channel), c.sigma_t, c.sigma_s, c.phase) for c in request.channels)
        return cls(depth_mm=request.depth_mm, media=media, n_above=request.n_above, n_medium=request.n_medium,
                   n_below=request.n_below, beam=beam, tank=tank, r_max_mm=request.r_max_mm, bins=request.bins)
