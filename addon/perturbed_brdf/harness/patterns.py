"""Test patterns with known inputs at every pixel, for checking renders against the core.

A pattern is a grid of tiles. Every tile holds the same texels (offset angle 0-89 degrees
along x, every tilt direction along y); each tile has its own light direction and exponent,
which the scene feeds to the shader through a second image. So one render covers every
texel x light x exponent, and the renderer's output can be compared pixel by pixel with
``brdf.shade`` on the same inputs.

World frame of the scenes: the plane lies in z = 0 with N = +z, T = +x (U) and +y = +V.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import bake, brdf, lamps

#: Offset angles (degrees) of the texel columns, denser near 0 where the highlight is.
ANGLES_DEG = (0.0, 0.25, 0.5, 1, 2, 3, 5, 7.5, 10, 12.5, 15, 20, 25, 30, 35, 40, 45, 50, 55,
              60, 65, 70, 80, 89)
TILTS = 16  # tilt directions, every 360/16 degrees
#: The lengths of the odd tilt rows' normals: a filtered (mip-mapped) map's texels are shorter
#: than one, which only the filter-aware variants (``brdf.FILTERED``) read; even rows stay unit.
SHORTENED = (0.97, 0.9, 0.75, 0.5)
#: (elevation, azimuth) in degrees of the light in the tangent frame: overhead, oblique,
#: grazing (2, 0.5 degrees) and below the surface (-5, and -90 = L = -V for the top view).
LIGHTS_DEG = ((90, 0), (60, 30), (45, 200), (30, 0), (30, 120), (20, 290), (10, 45), (5, 170),
              (2, 0), (2, 240), (0.5, 90), (-5, 30), (-90, 0))
EXPONENTS = (1.0, 50.0, 1000.0, 10000.0)
#: Camera views of the pattern scene: name -> camera rotation (XYZ Euler, degrees); the
#: orthographic camera looks along its local -z.
VIEWS = {
    "top": (0.0, 0.0, 0.0),  # V = +z, straight over the plane
    "oblique": (55.0, 0.0, 20.0),  # V 55 degrees from the normal
    "below": (180.0, 0.0, 0.0),  # the back face: Cycles flips N towards the viewer
}


def direction(elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    e, a = np.radians(elevation_deg), np.radians(azimuth_deg)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


@dataclass
class Pattern:
    """Per-pixel inputs (rows, cols, ...), rows in bpy order (row 0 = v = 0, the bottom)."""

    normal: np.ndarray  # (H, W, 3) tangent-space texel normals (``SHORTENED`` rows), float32
    light: np.ndarray  # (H, W, 3) unit light direction in the tangent frame, float32
    exponent: np.ndarray  # (H, W)
    tile_light: np.ndarray  # (H, W) index into lights
    lights: tuple
    exponents: tuple

    @property
    def shape(self) -> tuple[int, int]:
        return self.normal.shape[:2]

    def offset_map(self, layout: str = "cos_sin_tilt") -> np.ndarray:
        """The offset map (H, W, k) of the texels in ``layout``, float32."""
        return bake.encode_layout(self.normal, layout)

    def normal_map(self) -> np.ndarray:
        """The classic reference's map (H, W, 3): ``(n + 1) / 2``, float32."""
        return ((self.normal + np.float32(1)) * np.float32(0.5)).astype(np.float32)


def build(angles=ANGLES_DEG, tilts: int = TILTS, lights=LIGHTS_DEG, exponents=EXPONENTS,
          columns: int | None = None) -> Pattern:
    """Tiles of ``len(angles) x tilts`` texels, one per light x exponent, ``columns`` per row."""
    a = np.radians(np.asarray(angles, float))
    phi = 2 * np.pi * np.arange(tilts) / tilts
    A, P = np.meshgrid(a, phi)  # (tilts, angles)
    tile = np.stack([np.sin(A) * np.cos(P), np.sin(A) * np.sin(P), np.cos(A)], -1)
    rows_ = np.arange(tilts)
    length = np.where(rows_ % 2 == 1, np.take(SHORTENED, (rows_ // 2) % len(SHORTENED)), 1.0)
    tile = tile * length[:, None, None]
    combos = [(li, e) for e in exponents for li in range(len(lights))]
    cols = columns or int(np.ceil(np.sqrt(len(combos))))
    rows = int(np.ceil(len(combos) / cols))
    th, tw = tile.shape[:2]
    H, W = rows * th, cols * tw
    normal = np.tile(np.array([0.0, 0.0, 1.0]), (H, W, 1))
    light = np.tile(direction(90, 0), (H, W, 1))
    expo = np.ones((H, W))
    tl = np.zeros((H, W), int)
    for k, (li, e) in enumerate(combos):
        r, c = divmod(k, cols)
        sl = np.s_[r * th:(r + 1) * th, c * tw:(c + 1) * tw]
        normal[sl] = tile
        light[sl] = direction(*lights[li])
        expo[sl] = e
        tl[sl] = li
    return Pattern(normal.astype(np.float32), light.astype(np.float32), expo, tl,
                   tuple(lights), tuple(exponents))


def expected(p: Pattern, method: str, *, view, normal=(0, 0, 1), tangent=(1, 0, 0),
             bitangent_sign: float = 1.0, sine_g: str = "exact", sine_dg: str = "map",
             layout: str = "cos_sin_tilt", texel_index=None, filtered: str = "none",
             **material) -> np.ndarray:
    """The core's float32 radiance (H, W, 3) for the pattern seen from ``view``.

    ``texel_index`` (rows, cols) of the same shape picks, per rendered pixel, the pattern
    texel it shows (from a UV render); default: pixel = texel. ``material``: ``exponent`` is
    per pixel; the rest (colours, ambient, iso_sign, perturb_diffuse) go to shade/radiance.
    """
    if texel_index is not None:
        r, c = texel_index
        take = lambda x: x[r, c]  # noqa: E731
    else:
        take = lambda x: x  # noqa: E731
    n_ts = take(p.normal)
    if method == "classic":  # what the shader sees: 2 (rgb - 0.5) of the stored map
        rgb = take(p.normal_map())
        tex = brdf.Texels(np.float32(2) * (rgb - np.float32(0.5)), None, None, None)
    else:
        tex = bake.decode_layout(take(p.offset_map(layout)), layout, np.float32)
    shape = n_ts.shape[:-1]
    bc = lambda v: np.broadcast_to(np.asarray(v, np.float32), shape + (3,))  # noqa: E731
    shade_kw = {k: material[k] for k in ("perturb_diffuse", "iso_sign") if k in material}
    col_kw = {k: material[k] for k in ("light_color", "strength", "diffuse_color",
                                       "specular_color", "ambient") if k in material}
    # the pattern's lamp is a sun per texel: its scale from the core's lamp (paper: as given)
    col_kw["strength"] = float(lamps.light_at(np.zeros(3), "sun", (0.0, 0.0, 1.0),
                                              strength=material.get("strength", 1.0),
                                              radiometry=material.get("radiometry", "paper"))[1])
    expo = take(p.exponent)
    out = np.zeros(shape + (3,), np.float32)
    for e in np.unique(expo):  # shade takes one exponent
        m = expo == e
        s = brdf.shade(method, normal=bc(normal)[m], tangent=bc(tangent)[m], light=take(p.light)[m],
                       view=bc(view)[m], texels=brdf.Texels(*(None if x is None else x[m] for x in
                                                              (tex.normal, tex.cos, tex.sin, tex.tilt,
                                                               tex.scaled))),
                       exponent=float(e), sine_g=sine_g, sine_dg=sine_dg,
                       bitangent_sign=bitangent_sign, filtered=filtered, **shade_kw)
        out[m] = brdf.radiance(s, **col_kw)
    return out
