"""The test-pattern scene: a plane under an orthographic camera, one pixel per texel.

The pattern's texels (offset map and normal map), light direction and exponent come from
three generated float images read with Closest interpolation, so every pixel has known
inputs. A UV render tells which texel each pixel shows (views other than straight down).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import bpy
import numpy as np

from ..core import bake
from . import patterns
from ..blender import material
from . import scene as sc


@dataclass
class PatternScene:
    scene: bpy.types.Scene
    plane: bpy.types.Object
    pattern: patterns.Pattern
    images: dict

    def camera(self, view: str) -> np.ndarray:
        """Point the camera for ``view``; returns the world view vector V."""
        h, w = self.pattern.shape
        rot = patterns.VIEWS[view]
        d = 5.0
        r = [math.radians(a) for a in rot]
        cam = self.scene.camera
        cam.rotation_euler = r
        bpy.context.view_layer.update()
        v = sc.view_vector(cam)
        cam.location = tuple(d * v)
        # Frame the plane: the larger render side spans ortho_scale; oblique views are
        # foreshortened and rotated, so fit the plane's projected corners.
        m = np.array(cam.matrix_world.to_3x3())
        sx, sy = self.plane.scale[0], self.plane.scale[1]
        corners = np.array([[x * sx, y * sy, 0] for x in (-1, 1) for y in (-1, 1)])
        proj = corners @ m  # camera-space x, y
        span_x, span_y = np.ptp(proj[:, 0]), np.ptp(proj[:, 1])
        aspect = w / h
        cam.data.ortho_scale = max(span_x, span_y * aspect) if w >= h else max(span_y, span_x / aspect)
        cam.data.shift_x = cam.data.shift_y = 0.0
        return v

    def texel_index(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rows, cols, valid) of the pattern texel under each pixel, from a UV render."""
        mats = self.plane.data.materials
        keep = list(mats)
        mat, tree = material.new_material("pb_uv")
        uv = tree.nodes.new("ShaderNodeTexCoord")
        em = tree.nodes.new("ShaderNodeEmission")
        out = tree.nodes.new("ShaderNodeOutputMaterial")
        tree.links.new(uv.outputs["UV"], em.inputs["Color"])
        tree.links.new(em.outputs["Emission"], out.inputs["Surface"])
        mats.clear()
        mats.append(mat)
        try:
            px = sc.render(self.scene)
        finally:
            mats.clear()
            for m in keep:
                mats.append(m)
            bpy.data.materials.remove(mat)
        h, w = self.pattern.shape
        fu, fv = px[..., 0] * w, px[..., 1] * h
        cols, rows = np.floor(fu).astype(int), np.floor(fv).astype(int)
        margin = 1e-3  # a sample this close to a texel border could land on either side
        valid = ((fu - cols > margin) & (fu - cols < 1 - margin) & (fv - rows > margin)
                 & (fv - rows < 1 - margin) & (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
                 & np.all(np.isfinite(px), -1))
        return np.clip(rows, 0, h - 1), np.clip(cols, 0, w - 1), valid


def build(pattern: patterns.Pattern, *, osl: bool = True, threads: int = 0) -> PatternScene:
    """Plane + camera + images; the caller adds the material (OSL or nodes)."""
    scene = sc.reset()
    h, w = pattern.shape
    sc.cycles_settings(scene, osl=osl, width=w, height=h, threads=threads)
    s = max(w, h)
    plane = sc.uv_plane(scene, "Pattern", w / s, h / s)
    sc.ortho_camera(scene, location=(0, 0, 5), rotation_deg=(0, 0, 0), scale=2.0)
    light_exp = np.concatenate([pattern.light, pattern.exponent[..., None]], -1)
    images = {"offset": sc.float_image("pb_offset", pattern.offset_map()),
              "normal": sc.float_image("pb_normal", pattern.normal_map()),
              "light": sc.float_image("pb_light", light_exp)}
    for layout in bake.LAYOUTS:  # "offset" is cos_sin_tilt; every layout by its name too
        images[f"offset {layout}"] = (images["offset"] if layout == "cos_sin_tilt" else
                                      sc.float_image(f"pb_offset_{layout}", pattern.offset_map(layout)))
    return PatternScene(scene, plane, pattern, images)
