"""Cross-check of the photon tracer against an independent forward model built from Mitsuba 3.

Both sides compute the same quantity: the all-orders irradiance per unit beam power (mm⁻²) that a
pencil beam, entering a liquid layer of depth L at the origin along +z, puts on each annulus of the
screen z = L (docs/physics.md §5, "Independent check").  The layer is index-matched, or (``n_medium``
> 1) has air above it and a screen side matched to the liquid.

* Tracer: :func:`tracer_screen` runs the OpenCL kernel in a cylindrical tank of radius
  ``wall_radius_mm`` (absorbing walls) and sums the radial tallies of orders 0, 1 and ≥ 2.  Its
  standard errors come from the kernel's 64 independent photon batches.
* Mitsuba: :func:`mitsuba_screen` uses reciprocity instead of light tracing.  Each annulus A of the
  screen is made a Lambertian emitter of unit radiance facing the liquid, and a ``radiancemeter`` at
  the beam's entry point, looking along the beam, measures the radiance L_A that reaches it against
  the beam direction; by reciprocity the beam power landing in A is P0·L_A, so the mean irradiance is
  Ē_A = L_A / |A|.  Mitsuba's ``volpath`` integrator does the transport (its ``homogeneous`` medium,
  its ``hg`` or ``tabphase`` phase sampling, its next-event estimation towards the emitter); three
  annuli go into one render through the R, G and B channels of a grey medium.  Standard errors come
  from independent renders with different seeds.  The same seeds give the same numbers only up to the
order in which Mitsuba lists the scene's emitters, which can change from one scene load to the next
(observed: two states, ~1 % apart in an outer annulus): statistically equivalent, not bit-identical.
With ``max_depth = 2`` the same set-up gives the
  unscattered plus singly scattered light only.

The geometry on the Mitsuba side: the liquid is a box |x|, |y| ≤ ``wall_radius_mm``, 0 ≤ z ≤ L + 1 mm
with a null (index-matched) boundary, or a ``dielectric`` top under air (radiance in air is then the
liquid's over n², so the power fraction is n²·L_A); the plane z = L is covered by black surfaces (the annuli, and a
black ring out to twice the wall) so that nothing crosses it, which is the tracer's screen: light that
reaches z = L leaves.  The emitters sit inside the medium, at exactly z = L: an emitter outside the
liquid would need a gap larger than Mitsuba's ray offset (~1e-2 mm at these coordinates).  Light
beyond the walls is lost on both sides (Mitsuba's box corners hold medium the tracer's cylinder lacks;
what wanders there and comes back inside r_max is far below the noise).  The sensor sits 0.4 µm off
the axis so that its ray does not hit the centre vertex of the triangulated disk exactly.

Mitsuba is the optional extra ``phasecat[render]``: it is imported on first use, with a clear error
when it is missing.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import finite_number
from ..phase import HenyeyGreenstein, PhaseModel
from .scene import Medium, SlabScene, Tank
from .tally import batch_mean_stderr

__all__ = [
    "CrossCase",
    "CrossComparison",
    "ScreenEstimate",
    "analytic_single",
    "compare_screens",
    "mitsuba_screen",
    "tracer_screen",
]

#: Triangle-fan segments of each annulus polygon: its area is within 7e-6 of the true annulus.
SEGMENTS = 1024
#: Lateral offset of the sensor from the axis (mm): far below any annulus width.
SENSOR_OFFSET_MM = (3e-4, 2e-4)


@dataclass(frozen=True)
class CrossCase:
    """A matched slab, a pencil beam and screen annuli out to ``theta_max_deg`` (θ = atan(r/L)).

    ``sigma_t`` (mm⁻¹), ``albedo`` in [0, 1], ``phase`` a phase model or spec; ``annuli`` equal-width
    annuli from r = 0 to L·tan(θ_max); the walls at ``wall_factor``·r_max.  ``n_medium``: the liquid's
    refractive index under air (1: index-matched); the screen side is matched to the liquid, as the
    multiple-scattering fit models a rig (only the top surface refracts and reflects).
    """

    depth_mm: float
    sigma_t: float
    albedo: float
    phase: Any = "hg:0.9"
    annuli: int = 24
    theta_max_deg: float = 70.0
    wall_factor: float = 3.0
    n_medium: float = 1.0

    def __post_init__(self) -> None:
        L = finite_number("depth_mm", self.depth_mm, "mm")
        st = finite_number("sigma_t", self.sigma_t, "mm⁻¹")
        a = finite_number("albedo", self.albedo, "")
        th = finite_number("theta_max_deg", self.theta_max_deg, "°")
        wf = finite_number("wall_factor", self.wall_factor, "")
        if L <= 0:
            raise ValueError(f"depth_mm = {self.depth_mm!r} must be > 0 (mm)")
        if st <= 0:
            raise ValueError(f"sigma_t = {self.sigma_t!r} must be > 0 (mm⁻¹)")
        if not 0.0 <= a <= 1.0:
            raise ValueError(f"albedo = {self.albedo!r} must lie in [0, 1]")
        if not 0.0 < th < 89.0:
            raise ValueError(f"theta_max_deg = {self.theta_max_deg!r} must lie in (0, 89)")
        n = finite_number("n_medium", self.n_medium, "refractive index")
        if not 1.0 <= n <= 4.0:
            raise ValueError(f"n_medium = {self.n_medium!r} must lie in [1, 4]")
        if wf < 1.1:
            raise ValueError(f"wall_factor = {self.wall_factor!r} must be ≥ 1.1")
        if isinstance(self.annuli, bool) or not isinstance(self.annuli, int) or not 2 <= self.annuli <= 300:
            raise ValueError(f"annuli = {self.annuli!r} must be an integer in [2, 300]")

    @property
    def r_max_mm(self) -> float:
        return float(self.depth_mm) * math.tan(math.radians(float(self.theta_max_deg)))

    @property
    def wall_radius_mm(self) -> float:
        return float(self.wall_factor) * self.r_max_mm

    @property
    def r_edges_mm(self) -> np.ndarray:
        return np.linspace(0.0, self.r_max_mm, self.annuli + 1)

    @property
    def medium(self) -> Medium:
        return Medium("G", float(self.sigma_t), float(self.albedo) * float(self.sigma_t), self.phase)

    def scene(self) -> SlabScene:
        """The tracer's scene: pencil beam, cylindrical tank, the annuli as bins; air above the liquid,
        the screen side matched to it."""
        n = float(self.n_medium)
        return SlabScene(depth_mm=float(self.depth_mm), media=(self.medium,), n_above=1.0, n_medium=n, n_below=n,
                         tank=Tank("cylinder", radius_mm=self.wall_radius_mm), r_max_mm=self.r_max_mm,
                         bins=self.annuli)


@dataclass(frozen=True)
class ScreenEstimate:
    """Mean irradiance per unit beam power (mm⁻²) per annulus, its standard error, and the power
    fraction reaching the screen inside the walls (``transmitted``) ± its standard error."""

    r_edges_mm: np.ndarray
    irradiance: np.ndarray
    stderr: np.ndarray
    transmitted: float
    transmitted_stderr: float
    samples: int  #: photons traced (tracer) or sensor paths (Mitsuba)
    label: str

    @property
    def r_mid_mm(self) -> np.ndarray:
        return 0.5 * (self.r_edges_mm[1:] + self.r_edges_mm[:-1])


def tracer_screen(case: CrossCase, *, photons: int, seed: int = 1, order: str = "all") -> ScreenEstimate:
    """The OpenCL tracer's screen profile: ``order`` "all" (0 + 1 + ≥2) or "single" (0 + 1)."""
    from .opencl import get_runtime, run_opencl

    if order not in ("all", "single"):
        raise ValueError(f"order = {order!r} must be 'all' or 'single'")
    scene = case.scene()
    bt = run_opencl(scene, scene.media[0], photons=int(photons), seed=int(seed))
    rows = [0, 1, 2] if order == "all" else [0, 1]
    m, s = batch_mean_stderr(bt.radial[:, rows, :].sum(axis=1), bt.photons)
    area = math.pi * np.diff(scene.r_edges_mm**2)
    # all orders: the whole screen inside the walls (unscattered + diffuse transmittance rows); the
    # scalar rows do not split orders ≥ 1, so orders 0 and 1 count the annuli only
    tr = bt.scalars[:, 1] + bt.scalars[:, 2] if order == "all" else bt.radial[:, rows, :].sum(axis=(1, 2))
    t, ts = batch_mean_stderr(tr, bt.photons)
    return ScreenEstimate(scene.r_edges_mm, m / area, s / area, float(t), float(ts), bt.total_photons,
                          f"photon tracer ({get_runtime().description})")


def analytic_single(case: CrossCase) -> ScreenEstimate:
    """The exact unscattered plus singly scattered light per annulus (pipelines/forward/), no noise."""
    from . import analytic

    scene = case.scene()
    med = scene.media[0]
    t0 = math.exp(-med.sigma_t * scene.depth_mm)
    e = analytic.order0_profile(scene, t0) + analytic.order1_profile(scene, med)
    area = math.pi * np.diff(scene.r_edges_mm**2)
    return ScreenEstimate(scene.r_edges_mm, e, np.zeros_like(e), float(np.sum(e * area)), 0.0, 0,
                          "exact single scattering (pipelines.forward)")


# --------------------------------------------------------------------------------------------
# Mitsuba 3
# --------------------------------------------------------------------------------------------


def _mitsuba() -> Any:
    try:
        from ..render import _mi
    except ImportError as exc:  # pragma: no cover - the render module itself imports no Mitsuba
        raise ImportError(f"the Mitsuba cross-check needs phasecat.pipelines.render: {exc}") from exc
    try:
        return _mi()
    except ImportError as exc:
        raise ImportError("the Mitsuba cross-check needs Mitsuba 3: install the optional extra "
                          f"'phasecat[render]' (pip install 'phasecat[render]'); {exc}") from exc


def _phase_dict(phase: PhaseModel, mode: str) -> dict[str, Any]:
    if mode not in ("auto", "tabphase"):
        raise ValueError(f"phase_mode = {mode!r} must be 'auto' or 'tabphase'")
    if mode == "auto" and isinstance(phase, HenyeyGreenstein):
        return {"type": "hg", "g": float(phase.g)}
    from ..render import _tabphase_string, tabulate_phase

    tab = tabulate_phase(phase)
    if tab.truncated_fraction > 0:
        raise ValueError(f"phase {getattr(phase, 'name', phase)!r} has a forward peak narrower than Mitsuba's "
                         "finest tabphase grid: the cross-check needs it untruncated")
    return {"type": "tabphase", "values": _tabphase_string(tab.values)}


def _annulus_obj(r0: float, r1: float) -> str:
    from ..render import _Mesh

    m = _Mesh(SEGMENTS)
    m.annulus(r0, r1, 0.0, up=False)  # normal −y, which the transform turns to −z (towards the liquid)
    return m.text()


def _polygon_area(r0: float, r1: float) -> float:
    return 0.5 * SEGMENTS * math.sin(2.0 * math.pi / SEGMENTS) * (r1 * r1 - r0 * r0)


def _tank_shapes(mi: Any, medium: dict[str, Any], L: float, W: float, n: float) -> dict[str, Any]:
    """The liquid 0 ≤ z ≤ L + 1, |x|, |y| ≤ W: a null-walled cube when index-matched, else six rectangles
    with a dielectric top (air above) and null sides and bottom; normals point out of the liquid."""
    T = mi.ScalarTransform4f
    h = 0.5 * (L + 1.0)
    if n == 1.0:
        return {"tank": {"type": "cube", "bsdf": {"type": "null"}, "interior": medium,
                         "to_world": T.translate([0.0, 0.0, h]) @ T.scale([W, W, h])}}
    null = {"type": "null"}
    faces = {
        "top": (T.rotate([1.0, 0.0, 0.0], 180.0) @ T.scale([W, W, 1.0]),
                {"type": "dielectric", "int_ior": n, "ext_ior": 1.0}),
        "bottom": (T.translate([0.0, 0.0, L + 1.0]) @ T.scale([W, W, 1.0]), null),
        "side_px": (T.translate([W, 0.0, h]) @ T.rotate([0.0, 1.0, 0.0], 90.0) @ T.scale([h, W, 1.0]), null),
        "side_mx": (T.translate([-W, 0.0, h]) @ T.rotate([0.0, 1.0, 0.0], -90.0) @ T.scale([h, W, 1.0]), null),
        "side_py": (T.translate([0.0, W, h]) @ T.rotate([1.0, 0.0, 0.0], -90.0) @ T.scale([W, h, 1.0]), null),
        "side_my": (T.translate([0.0, -W, h]) @ T.rotate([1.0, 0.0, 0.0], 90.0) @ T.scale([W, h, 1.0]), null),
    }
    return {f"tank_{k}": {"type": "rectangle", "to_world": tw, "bsdf": bsdf, "interior": medium}
            for k, (tw, bsdf) in faces.items()}


def mitsuba_screen(
    case: CrossCase, *, spp: int, batches: int = 32, seed: int = 0, max_depth: int = -1,
    phase_mode: str = "auto",
) -> ScreenEstimate:
    """Mitsuba's screen profile by reciprocity (module docstring): ``batches`` independent renders of
    ``spp`` sensor paths per group of three annuli; ``max_depth`` = −1 for all orders, 2 for the
    unscattered plus singly scattered light.  ``phase_mode``: "auto" (``hg`` for HG, ``tabphase``
    otherwise) or "tabphase" (always the table)."""
    if isinstance(spp, bool) or int(spp) != spp or spp < 1:
        raise ValueError(f"spp = {spp!r} must be a positive integer")
    if isinstance(batches, bool) or int(batches) != batches or batches < 2:
        raise ValueError(f"batches = {batches!r} must be an integer ≥ 2")
    if isinstance(seed, bool) or int(seed) != seed or not 0 <= seed < 4000:
        raise ValueError(f"seed = {seed!r} must be an integer in [0, 4000) (Mitsuba's seeds are 32-bit)")
    if max_depth != -1 and max_depth < 1:
        raise ValueError(f"max_depth = {max_depth!r} must be −1 (unlimited) or ≥ 1")
    mi = _mitsuba()
    T = mi.ScalarTransform4f
    L = float(case.depth_mm)
    W = case.wall_radius_mm
    edges = case.r_edges_mm
    med = case.medium
    medium: dict[str, Any] = {"type": "homogeneous", "sigma_t": float(med.sigma_t), "albedo": float(med.albedo),
              "phase": _phase_dict(med.phase, phase_mode)}
    on_screen = T.translate([0.0, 0.0, L]) @ T.rotate([1.0, 0.0, 0.0], 90.0)
    ox, oy = SENSOR_OFFSET_MM
    # slots: the annuli, then the rest of the screen inside the walls (for the transmitted power)
    rings = [(float(edges[k]), float(edges[k + 1])) for k in range(case.annuli)] + [(float(edges[-1]), W)]
    groups = [list(range(i, min(i + 3, len(rings)))) for i in range(0, len(rings), 3)]
    radiance = np.zeros((batches, len(rings)))
    with tempfile.TemporaryDirectory(prefix="phasecat-crosscheck-") as tmp:
        def obj(name: str, r0: float, r1: float) -> str:
            path = os.path.join(tmp, f"{name}.obj")
            with open(path, "w", encoding="utf-8") as fh:
                fh.write(_annulus_obj(r0, r1))
            return path

        black = {"type": "diffuse", "reflectance": 0.0}
        outside = obj("outside", W, 2.0 * W)
        files = [obj(f"ring{k}", r0, r1) for k, (r0, r1) in enumerate(rings)]
        for group in groups:
            d: dict[str, Any] = {
                "type": "scene",
                "integrator": {"type": "volpath", "max_depth": int(max_depth), "rr_depth": 1000},
                "sensor": {"type": "radiancemeter",
                           "to_world": T.look_at(origin=[ox, oy, -0.01], target=[ox, oy, 1.0], up=[0.0, 1.0, 0.0]),
                           "film": {"type": "hdrfilm", "width": 1, "height": 1, "rfilter": {"type": "box"},
                                    "pixel_format": "rgb"}},
                **_tank_shapes(mi, medium, L, W, float(case.n_medium)),
                "outside": {"type": "obj", "filename": outside, "to_world": on_screen, "bsdf": black},
            }
            # every ring is a black surface of the screen plane; the group's three also emit
            for k, path in enumerate(files):
                shape: dict[str, Any] = {"type": "obj", "filename": path, "to_world": on_screen, "bsdf": black}
                if k in group:
                    rgb = [0.0, 0.0, 0.0]
                    rgb[group.index(k)] = 1.0
                    shape["emitter"] = {"type": "area", "radiance": {"type": "rgb", "value": rgb}}
                d[f"ring{k}"] = shape
            scene = mi.load_dict(d)
            for b in range(batches):
                img = np.asarray(mi.render(scene, seed=int(seed) * 1_000_003 + b, spp=int(spp)), dtype=np.float64)
                px = img.reshape(-1)[:3]
                if not np.all(np.isfinite(px)):
                    raise RuntimeError("Mitsuba returned a non-finite radiance")
                for j, k in enumerate(group):
                    radiance[b, k] = px[j]
    area = np.array([_polygon_area(r0, r1) for r0, r1 in rings])
    counts = np.ones(batches)  # each render returns the mean over its spp paths
    # radiance in air is the liquid's over n² (Mitsuba's dielectric): the power fraction is n²·L_A
    radiance *= float(case.n_medium) ** 2
    m, s = batch_mean_stderr(radiance / area[None, :], counts)
    if max_depth == -1:
        t, ts = batch_mean_stderr(radiance.sum(axis=1), counts)
    else:
        t, ts = batch_mean_stderr(radiance[:, : case.annuli].sum(axis=1), counts)
    depth = "all orders" if max_depth == -1 else f"max_depth {max_depth}"
    return ScreenEstimate(edges, m[: case.annuli], s[: case.annuli], float(t), float(ts),
                          int(spp) * batches * len(groups),
                          f"Mitsuba {mi.__version__} {mi.variant()} volpath ({depth}, {medium['phase']['type']})")


# --------------------------------------------------------------------------------------------
# comparison
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CrossComparison:
    """Per-annulus pulls (a − b)/√(σa² + σb²) and whether the two sides agree within noise."""

    a: ScreenEstimate
    b: ScreenEstimate
    pulls: np.ndarray
    nsigma: float
    outside: int  #: annuli with |pull| > nsigma
    allowed: int  #: annuli allowed outside (allowed_fraction of the annuli rounded down, at least one)
    transmitted_pull: float

    @property
    def agree(self) -> bool:
        return self.outside <= self.allowed and abs(self.transmitted_pull) <= self.nsigma

    @property
    def chi2_per_dof(self) -> float:
        return float(np.mean(self.pulls**2))

    def rows(self, depth_mm: float) -> list[tuple[int, float, float, float, float, float]]:
        """(annulus, r_mid mm, θ deg, a, b, pull) per annulus."""
        r = self.a.r_mid_mm
        th = np.degrees(np.arctan(r / float(depth_mm)))
        return [(i, float(r[i]), float(th[i]), float(self.a.irradiance[i]), float(self.b.irradiance[i]),
                 float(self.pulls[i])) for i in range(r.size)]


def compare_screens(a: ScreenEstimate, b: ScreenEstimate, *, nsigma: float = 3.0,
                    allowed_fraction: float = 0.05) -> CrossComparison:
    """Test |a − b| ≤ nsigma·√(σa² + σb²) per annulus, allowing ``allowed_fraction`` of the annuli
    outside, rounded down but at least one (a 3σ test fails 0.3 % of annuli by chance with exact errors,
    and ~1 % with errors estimated from 16 batches), and the transmitted power within ``nsigma``."""
    if a.irradiance.shape != b.irradiance.shape or not np.allclose(a.r_edges_mm, b.r_edges_mm):
        raise ValueError("the two screen estimates have different annuli")
    if not (math.isfinite(nsigma) and nsigma > 0):
        raise ValueError(f"nsigma = {nsigma!r} must be a positive number")
    if not 0.0 <= allowed_fraction < 1.0:
        raise ValueError(f"allowed_fraction = {allowed_fraction!r} must lie in [0, 1)")
    for est in (a, b):
        if not (np.all(np.isfinite(est.irradiance)) and np.all(np.isfinite(est.stderr))):
            raise ValueError(f"{est.label}: non-finite irradiance or standard error")
    sig = np.hypot(a.stderr, b.stderr)
    if np.any(sig <= 0):
        raise ValueError("an annulus has zero combined standard error: more samples are needed")
    pulls = (a.irradiance - b.irradiance) / sig
    ts = math.hypot(a.transmitted_stderr, b.transmitted_stderr)
    tpull = (a.transmitted - b.transmitted) / ts if ts > 0 else math.inf
    allowed = max(1, int(math.floor(allowed_fraction * pulls.size + 1e-9))) if allowed_fraction > 0 else 0
    return CrossComparison(a, b, pulls, float(nsigma), int(np.sum(np.abs(pulls) > nsigma)), allowed, float(tpull))
