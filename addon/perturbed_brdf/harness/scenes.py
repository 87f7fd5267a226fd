"""The built-in comparison scenes, each defined here in one place (numpy only, no bpy).

A scene is a mesh, a height field (baked to an offset map and a normal map by the core), one
lamp, a camera and the exponents to compare. ``harness/scene_build.py`` turns a spec into a
Blender scene through the add-on's own operators.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def rings(n: int) -> np.ndarray:
    """Concentric relief on a disk (the paper's Fig. 1 subject): 14 rings, fading outwards."""
    y, x = (np.mgrid[0:n, 0:n] + 0.5) / n
    r = np.hypot(x - 0.5, y - 0.5) * 2
    return (0.5 + 0.5 * np.cos(2 * np.pi * 7 * r) * np.clip(1.2 - r, 0, 1)).astype(np.float32)


def bumps(n: int, count: int = 60, seed: int = 3) -> np.ndarray:
    """Procedural round bumps, tileable in u and v (wrap edges), for the sphere."""
    rng = np.random.default_rng(seed)
    y, x = (np.mgrid[0:n, 0:n] + 0.5) / n
    h = np.zeros((n, n))
    for cx, cy, rad, amp in zip(rng.random(count), rng.random(count), 0.02 + 0.05 * rng.random(count),
                                0.5 + 0.5 * rng.random(count)):
        dx = (x - cx + 0.5) % 1.0 - 0.5
        dy = (y - cy + 0.5) % 1.0 - 0.5
        h += amp * np.exp(-(dx * dx + dy * dy) / (2 * rad * rad))
    return (h / h.max()).astype(np.float32)


def tiles(n: int, count: int = 4) -> np.ndarray:
    """Bevelled square tiles with grout, tileable: the grazing plane's relief."""
    y, x = (np.mgrid[0:n, 0:n] + 0.5) / n
    fx, fy = (x * count) % 1.0, (y * count) % 1.0
    edge = np.minimum(np.minimum(fx, 1 - fx), np.minimum(fy, 1 - fy))
    return np.clip(edge / 0.08, 0, 1).astype(np.float32)


#: The engines ``compare`` renders its rows in (``scene_build.set_engine``), each with the
#: backend the auto choice builds there: Cycles OSL (the CPU), EEVEE, and Cycles SVM, the shader
#: program of every GPU (CUDA, HIP, Metal, OptiX), run here on the CPU.
ENGINE_BACKEND = {"cycles": "osl", "eevee": "nodes", "svm": "nodes"}
ENGINES = tuple(ENGINE_BACKEND)
#: What shades the rows in each engine, as the reports name it.
ENGINE_SHADING = {"cycles": "OSL", "eevee": "nodes (EEVEE)", "svm": "SVM (node materials: the GPU's shader program)"}


def osl_rows(engine: str) -> bool:
    """Whether ``engine``'s rows render with Cycles' OSL shading system (the truth always does)."""
    return ENGINE_BACKEND[engine] == "osl"


@dataclass(frozen=True)
class Lamp:
    kind: str  # "SUN" or "POINT"
    energy: float
    rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    location: tuple[float, float, float] = (0.0, 0.0, 3.0)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class SceneSpec:
    name: str
    title: str
    mesh: str  # "disk", "uv_sphere" or "plane"
    height: object  # callable: size -> (size, size) heights in [0, 1]
    strength: float  # bake strength (texel widths per full-range step)
    lamp: Lamp
    camera_location: tuple[float, float, float]
    camera_rotation_deg: tuple[float, float, float]
    lens_mm: float = 50.0
    uv_repeat: float = 1.0
    map_size: int = 512
    exponents: tuple[float, ...] = (20.0, 200.0)
    diffuse: tuple[float, float, float] = (0.5, 0.42, 0.35)
    specular: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.04
    notes: str = ""
    tags: tuple[str, ...] = field(default_factory=tuple)
    source_file: str | None = None  # a user's map instead of ``height``
    source_kind: str = "height"  # "height" or "normal" (for source_file)


def user_scene(path: str, kind: str = "height", strength: float = 8.0) -> SceneSpec:
    """A plane under a sun, seen at 40 degrees, showing a user's height or normal map."""
    if kind not in ("height", "normal"):
        raise ValueError(f"map kind must be height or normal, not {kind!r}")
    return SceneSpec("user", f"Your {kind} map on a plane, one sun", "plane", None, strength=strength,
                     lamp=Lamp("SUN", 1.4, rotation_deg=(40.0, 0.0, 30.0)),
                     camera_location=(0.0, -3.6, 3.0), camera_rotation_deg=(50.0, 0.0, 0.0), lens_mm=40.0,
                     notes=str(path), source_file=str(path), source_kind=kind)


def get(name: str, user_map: dict | None = None) -> SceneSpec:
    """A built-in scene by name, or ``user`` from ``{"path", "kind", "strength"}``."""
    if name == "user" and user_map:
        return user_scene(user_map["path"], user_map.get("kind", "height"), user_map.get("strength", 8.0))
    return SCENES[name]


SCENES: dict[str, SceneSpec] = {s.name: s for s in (
    SceneSpec("disk", "Disk with concentric relief, one sun", "disk", rings, strength=10.0,
              lamp=Lamp("SUN", 1.4, rotation_deg=(35.0, 0.0, 40.0)),
              camera_location=(0.0, -2.6, 2.6), camera_rotation_deg=(45.0, 0.0, 0.0), lens_mm=45.0,
              notes="the paper's Fig. 1 subject"),
    SceneSpec("sphere", "Sphere with procedural bumps, a point lamp", "uv_sphere", bumps, strength=14.0,
              lamp=Lamp("POINT", 60.0, location=(1.8, -2.2, 2.0)),
              camera_location=(0.0, -3.6, 0.4), camera_rotation_deg=(84.0, 0.0, 0.0), lens_mm=50.0,
              notes="curved surface, UV tangents, a lamp at finite distance"),
    SceneSpec("grazing", "Tiled plane at a grazing angle, low sun", "plane", tiles, strength=6.0,
              lamp=Lamp("SUN", 1.6, rotation_deg=(78.0, 0.0, 180.0)),
              camera_location=(0.0, -3.4, 0.55), camera_rotation_deg=(82.0, 0.0, 0.0), lens_mm=40.0,
              uv_repeat=3.0, notes="the hard case for highlights: g near 90 degrees"),
)}


@dataclass(frozen=True)
class Variant:
    """One rendered variant of a comparison scene at one exponent: the name the report shows,
    the key of its results (``"50/isotropic/lut"``) and the file stem of its render (no ``/``)."""

    exponent: float
    name: str

    @property
    def key(self) -> str:
        return f"{self.exponent:g}/{self.name}"

    @property
    def stem(self) -> str:
        return self.key.replace("/", "__")

    @classmethod
    def all(cls, exponents, variants) -> list["Variant"]:
        """Every (exponent, variant dict) pair, exponents outermost (the workers' order)."""
        return [cls(e, v["name"]) for e in exponents for v in variants]
