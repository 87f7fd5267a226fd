"""The node material in other engines/devices: EEVEE against Cycles SVM, and GPU devices.

EEVEE renders headless here through software GL (slow: one small frame). Its film is half
float, and its bilinear texture filtering does not sample exactly like Cycles', so the check
runs with Closest interpolation (then only the arithmetic is compared) and reports Linear too.
"""
from __future__ import annotations

import bpy
import numpy as np

from ..core import bake
from ..blender import material, runtime
from . import scene as sc

SIZE = 64


def _scene():
    """The example relief (concentric rings) on a plane, one texel per pixel, a sun from the
    upper right; the node material with the exact method."""
    scene = sc.reset()
    y, x = (np.mgrid[0:SIZE, 0:SIZE] + 0.5) / SIZE
    r = np.hypot(x - 0.5, y - 0.5)
    n = bake.normals_from_height((0.5 + 0.3 * np.cos(10 * r)).astype(np.float32), 6.0)
    img = sc.float_image("pb_rings_offset", bake.encode_layout(n, "cos_sin_tilt")[::-1])
    img.use_half_precision = False
    mesh = sc.uv_plane(scene, "Rings").data
    sc.ortho_camera(scene, location=(0, 0, 5), rotation_deg=(0, 0, 0), scale=2.0)
    mat, node = material.shader_material(
        "pb_rings", backend="nodes", offset_image=img,
        sockets=material.settings_to_sockets("exact", LightVector=(0.4, 0.2, 0.9), Exponent=30.0, Ambient=0.05))
    mesh.materials.append(mat)
    sc.cycles_settings(scene, osl=False, width=SIZE, height=SIZE)
    return scene, mat


def eevee_vs_cycles() -> dict:
    """Max / p99 / mean abs difference of EEVEE against Cycles SVM, Closest and Linear."""
    scene, mat = _scene()
    tex = next(n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeTexImage")
    out = {"size": SIZE, "scene": "rings plane, exact method, sun, n = 30"}
    for interp in ("Closest", "Linear"):
        tex.interpolation = interp
        scene.render.engine = "CYCLES"
        a = sc.render(scene)
        scene.render.engine = runtime.eevee_engine()
        scene.eevee.taa_render_samples = 1
        scene.render.filter_size = 0.0
        b = sc.render(scene)
        d = np.abs(a.astype(np.float64) - b)
        out[interp.lower()] = {"max_abs": float(d.max()), "p99_abs": float(np.percentile(d, 99)),
                               "mean_abs": float(d.mean()), "cycles_mean": float(a.mean()),
                               "nan": int((~np.isfinite(b)).sum())}
    return out


def gpu_devices() -> dict:
    """Which Cycles GPU device types this process can use (none here: no GPU)."""
    prefs = bpy.context.preferences.addons["cycles"].preferences
    found = {}
    for kind in ("OPTIX", "CUDA", "HIP", "ONEAPI", "METAL"):
        try:
            devs = prefs.get_devices_for_type(kind)
        except (TypeError, ValueError, RuntimeError):
            devs = []
        names = [d.name for d in devs if d.type != "CPU"]
        if names:
            found[kind] = names
    return found
