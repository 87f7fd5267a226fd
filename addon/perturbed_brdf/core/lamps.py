"""The lamps the material evaluates itself: where the light comes from and how much arrives.

Cycles gives OSL no light loop, so the shader (and the node group) evaluates each wired lamp
itself. This module is the definition both mirror (numpy, float64 where it is the reference).

Two radiometries:

* ``blender`` (the default): the lamp as Blender defines it, so the material sits beside
  native ones. The paper's lobes are scaled by ``E / pi``, with ``E`` the irradiance at
  normal incidence: a sun's strength (W/m^2); a point or spot lamp's power ``P`` (W) as
  intensity ``P / (4 pi)`` with inverse-square falloff, a spot masked by Blender's cone
  (``smoothstep((cos a - cos(size / 2)) / ((1 - cos(size / 2)) blend))``); an area lamp as a
  one-sided Lambert emitter of power ``P`` seen from its centre, ``P cos(e) / (pi d^2)`` (an
  approximation: exact far from the lamp). The diffuse lobe is then Cycles' Lambert
  ``kd / pi E cos q`` (times Cycles' bump-map correction, ``bump_shadowing``); the specular
  keeps the paper's unnormalized ``ks cos^n g``.
* ``paper``: the paper's falloff-free lamp: a direction or position and a constant scale
  (a sun's strength; a point or spot lamp's intensity ``P / (4 pi)``; an area lamp's ``P / pi``
  on its axis), no cone, no distance.

Measured against Cycles' Diffuse BSDF (``tests/test_artist_scene.py``): sun, point and spot
agree to float precision; the area lamp's error grows with its size over distance.
"""
from __future__ import annotations

import numpy as np

#: Lamp types the shader evaluates (its ``LightType``), in selector order.
LIGHT_TYPES: tuple[str, ...] = ("sun", "point", "spot", "area")
#: How a lamp's strength becomes the lobes' scale (the ``Radiometry`` selector).
RADIOMETRIES: tuple[str, ...] = ("blender", "paper")
#: Cycles' correction of a Lambert lobe under a shading normal (the ``BumpCorrection``
#: selector): ``ggx`` from Blender 4.5 (measured on 4.5 and 5.0), ``chiang`` in 4.2.
BUMP_CORRECTIONS: tuple[str, ...] = ("ggx", "chiang", "none")
#: Blender's lamp types, by the core's name.
BLENDER_TYPES = {"sun": "SUN", "point": "POINT", "spot": "SPOT", "area": "AREA"}


def smoothstep01(x):
    """Cycles' ``smoothstepf``: 0 below 0, 1 above 1, ``(3 - 2x) x^2`` between."""
    x = np.clip(x, 0.0, 1.0)
    return (3.0 - 2.0 * x) * x * x


def spot_mask(cos_axis, spot_size: float, spot_blend: float):
    """Blender's spot cone: 0 outside the cone of full angle ``spot_size`` (radians), 1 well
    inside, a smoothstep over the outer ``spot_blend`` of (1 - cos(size / 2))."""
    c = np.cos(0.5 * spot_size)
    width = (1.0 - c) * spot_blend
    inside = np.asarray(cos_axis) > c
    if width <= 0.0:
        return inside.astype(float)
    return np.where(inside, smoothstep01((np.asarray(cos_axis) - c) / width), 0.0)


def bump_shadowing(cos_nl, cos_np, cos_pl=None, kind: str = "ggx"):
    """Cycles' bump-map correction of a Lambert lobe (the material's Bump Map Correction, on
    by default) for a shading normal N' off the smooth normal N: the diffuse term's factor.

    ``ggx`` (Blender 4.5 on; Conty Estevez, Lecocq and Stein): GGX masking
    ``G1 = 2 / (1 + sqrt(1 + a2 tan^2 i))`` at ``cos i = |N.L|``, ``a2 = min(tan^2(N, N') / 8, 1)``.
    ``chiang`` (4.2; Chiang, Li and Burley): ``g = (N.L) / ((N'.L)(N.N'))`` (``cos_pl`` = N'.L),
    1 above 1, 0 below 0, ``g + g^2 - g^3`` between. ``none``: 1. All are 1 when N' = N."""
    if kind not in BUMP_CORRECTIONS:
        raise ValueError(f"unknown bump correction {kind!r}; choose one of {', '.join(BUMP_CORRECTIONS)}")
    cos_nl = np.asarray(cos_nl, np.float64)
    cos_np = np.asarray(cos_np, np.float64)
    if kind == "none":
        return np.ones(np.broadcast(cos_nl, cos_np).shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        if kind == "chiang":
            den = np.asarray(cos_pl, np.float64) * cos_np
            g = np.where(den != 0.0, cos_nl / np.where(den != 0.0, den, 1.0), 0.0)
            return np.where(g >= 1.0, 1.0, np.where(g < 0.0, 0.0, g + g * g - g * g * g))
        cos_i, cos_d = np.abs(cos_nl), np.abs(cos_np)
        a2 = np.clip(0.125 * (1.0 / (cos_d * cos_d) - 1.0), 0.0, 1.0)
        tan2_i = (1.0 - cos_i * cos_i) / (cos_i * cos_i)
        g = 2.0 / (1.0 + np.sqrt(1.0 + a2 * tan2_i))
    return np.where((cos_d >= 1.0) | (cos_i >= 1.0), 1.0, np.where(cos_i < 1e-6, 0.0, g))


def light_at(position, light_type: str, vector, *, strength: float = 1.0, radiometry: str = "blender",
             axis=(0.0, 0.0, -1.0), spot_size: float = np.pi / 4, spot_blend: float = 0.15):
    """(L, scale) at surface points ``position`` (..., 3): the unit vector towards the lamp and
    the factor on the paper's lobes (``Strength`` in ``brdf.radiance``).

    ``vector``: a sun's direction towards it, or the lamp's position; ``axis``: the direction a
    spot or area lamp emits along (its -Z in world space); ``strength``: Blender's energy."""
    if light_type not in LIGHT_TYPES:
        raise ValueError(f"unknown lamp type {light_type!r}; choose one of {', '.join(LIGHT_TYPES)}")
    if radiometry not in RADIOMETRIES:
        raise ValueError(f"unknown radiometry {radiometry!r}; choose one of {', '.join(RADIOMETRIES)}")
    P = np.asarray(position, np.float64)
    v = np.asarray(vector, np.float64)
    if light_type == "sun":
        L = np.broadcast_to(v / np.linalg.norm(v), P.shape)
        scale = np.full(P.shape[:-1], strength / np.pi if radiometry == "blender" else strength)
        return L, scale
    to = v - P
    d2 = np.sum(to * to, -1)
    L = to / np.sqrt(d2)[..., None]
    if radiometry == "paper":
        k = 1.0 / np.pi if light_type == "area" else 1.0 / (4.0 * np.pi)
        return L, np.full(P.shape[:-1], strength * k)
    a = np.asarray(axis, np.float64)
    cos_e = np.sum(-L * (a / np.linalg.norm(a)), -1)
    if light_type == "area":
        return L, strength * np.maximum(cos_e, 0.0) / (np.pi * np.pi * d2)
    scale = strength / (4.0 * np.pi * np.pi * d2)
    if light_type == "spot":
        scale = scale * spot_mask(cos_e, spot_size, spot_blend)
    return L, scale


def approximations(light_type: str, *, size: float = 0.0, size_y: float | None = None, radius: float = 0.0,
                   angle: float = 0.0, shadows: str = "", node_tree: bool = False, bounces: int = 0) -> list[str]:
    """What the material models only approximately for one Blender lamp (empty when it models
    the lamp as Blender does): the lines a scene-file report gives per lamp, so that a user knows
    where the comparison with the native render is not like for like.

    ``size`` / ``size_y``: an area lamp's size (m); ``radius``: a point or spot lamp's soft
    radius (m); ``angle``: a sun's angular diameter (radians); ``shadows``: what the wiring built
    (``blender.wiring._wire_one``'s record); ``node_tree``: the lamp's own emission nodes are in use;
    ``bounces``: the scene's light bounces (the material takes direct light only)."""
    out = []
    if light_type == "area":
        sy = size if size_y is None else size_y
        out.append(f"area lamp {size:g} x {sy:g} m: shaded as a Lambert emitter at its centre, "
                   "P cos(e) / (pi d^2), exact only far from the lamp; native integrates the whole area")
    # traced: the OSL backend's one shadow ray; a node material's shadows are Cycles' own, soft
    hard = " and hard shadows" if shadows.startswith("traced") else ""
    if light_type in ("point", "spot") and radius > 0.0:
        out.append(f"soft radius {radius:g} m: a point lamp's highlight{hard}; native's are soft")
    if light_type == "sun" and angle > 0.0:
        out.append(f"angle {np.degrees(angle):.3g} degrees: a distant point's highlight{hard}; native's are soft")
    if node_tree:
        out.append("its emission nodes are not read: colour and strength as the lamp's own settings give them")
    if bounces > 0:
        out.append(f"direct light only: none of this lamp's light reaches a converted material by a bounce "
                   f"(native has the scene's {bounces})")
    return out
