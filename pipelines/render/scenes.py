"""The three preview scenes as Mitsuba scene dicts (scene units are millimetres).

* ``tank``  — a 44 mm cube of the liquid, turned 30° on a grey floor;
* ``sphere`` — a 48 mm ball of the liquid, floating;
* ``glass`` — a drinking glass (n = 1.5, 2 mm wall) filled 40 mm high, on the floor.

Each scene stands in front of a checkerboard light box (so transmission, absorption colour and the
blur of forward scattering are visible) and under a rectangular top light (so the glow of multiple
scattering is).  The liquid's surface is a dielectric of index ``ior`` (1.33 by default; ``ior = 1``
gives an index-matched, invisible boundary).  The glass is a triangle mesh written as OBJ files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

SCENES: tuple[str, ...] = ("tank", "sphere", "glass")

#: index of the glass of the ``glass`` scene
GLASS_IOR = 1.5

#: half the smallest extent of each scene's liquid, mm
SCENE_RADIUS_MM: dict[str, float] = {"tank": 22.0, "sphere": 24.0, "glass": 20.0}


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
