"""Scene plumbing shared by the headless jobs: reset, Cycles settings, images, camera, render.

Nothing here is specific to one job; the material itself comes from ``material.py``.
"""
from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import bpy
import numpy as np

from ..blender import runtime


def reset() -> bpy.types.Scene:
    """An empty factory scene (one scene per process: bpy keeps global state)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    runtime.setup()
    return bpy.context.scene


def cycles_settings(scene: bpy.types.Scene, *, osl: bool, samples: int = 1, threads: int = 0,
                    width: int, height: int, filter_width: float = 0.01) -> None:
    """Deterministic, direct-emission Cycles settings for pixel-exact comparisons.

    One sample with a tiny pixel filter puts the sample at the pixel centre; no bounces,
    denoising, dithering or adaptive sampling; linear output.
    """
    scene.render.engine = "CYCLES"
    c = scene.cycles
    c.device = "CPU"
    c.shading_system = osl
    c.samples = samples
    c.use_adaptive_sampling = False
    c.use_denoising = False
    c.max_bounces = 0
    c.seed = 0
    c.pixel_filter_type = "BOX"
    c.filter_width = filter_width
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.render.dither_intensity = 0.0
    scene.render.film_transparent = False
    scene.render.threads_mode = "FIXED" if threads else "AUTO"
    if threads:
        scene.render.threads = threads
    scene.view_settings.view_transform = "Standard"
    s = scene.render.image_settings
    s.file_format = "OPEN_EXR"
    s.color_depth = "32"
    s.exr_codec = "ZIP"
    s.color_mode = "RGB"


def float_image(name: str, pixels: np.ndarray) -> bpy.types.Image:
    """A generated float32 Non-Color image from (rows, cols, 1-4) values, row 0 at the bottom.

    Alpha is Channel Packed, so a fourth channel is data, never multiplied into the colour.
    """
    px = np.asarray(pixels, np.float32)
    h, w, k = px.shape
    rgba = np.zeros((h, w, 4), np.float32)
    rgba[..., 3] = 1.0
    rgba[..., :k] = px
    img = bpy.data.images.new(name, w, h, alpha=True, float_buffer=True)
    img.colorspace_settings.name = "Non-Color"
    img.alpha_mode = "CHANNEL_PACKED"
    img.pixels.foreach_set(rgba.ravel())
    img.pack()  # generated pixels would be lost on save; a render farm needs them in the .blend
    return img


def uv_plane(scene, name: str, sx: float = 1.0, sy: float = 1.0) -> bpy.types.Object:
    """A quad from (-sx, -sy) to (sx, sy) in z = 0 with UVs 0..1 (T = +x, B = +y)."""
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)], [], [(0, 1, 2, 3)])
    uv = mesh.uv_layers.new(name="UVMap")
    for loop, co in zip(uv.data, [(0, 0), (1, 0), (1, 1), (0, 1)]):
        loop.uv = co
    ob = bpy.data.objects.new(name, mesh)
    ob.scale = (sx, sy, 1.0)
    scene.collection.objects.link(ob)
    return ob


def ortho_camera(scene, *, location, rotation_deg, scale: float) -> bpy.types.Object:
    cam = bpy.data.cameras.new("Camera")
    cam.type = "ORTHO"
    cam.ortho_scale = scale
    cam.clip_start, cam.clip_end = 0.01, 100.0
    ob = bpy.data.objects.new("Camera", cam)
    scene.collection.objects.link(ob)
    ob.location = location
    ob.rotation_euler = tuple(math.radians(a) for a in rotation_deg)
    scene.camera = ob
    return ob


def view_vector(camera: bpy.types.Object) -> np.ndarray:
    """Unit vector from the surface to an orthographic camera (its local +z in world)."""
    bpy.context.view_layer.update()
    m = camera.matrix_world
    v = np.array([m[0][2], m[1][2], m[2][2]], float)
    return v / np.linalg.norm(v)


def sweep(scene, warm_up: bool = False):
    """One sweep of the scene as it is, by the timing protocol (``harness.timing.sweep``: a
    1-sample warm-up if asked, then timed renders at each of ``timing.sample_counts``)."""
    from . import timing
    # Cycles' samples per pixel, or EEVEE's anti-aliasing samples
    owner, prop = (scene.cycles, "samples") if scene.render.engine == "CYCLES" else (scene.eevee, "taa_render_samples")

    def set_samples(n):
        setattr(owner, prop, n)
    return timing.sweep(lambda: bpy.ops.render.render(), getattr(owner, prop), set_samples, warm_up)


def render(scene, path: os.PathLike | str | None = None) -> np.ndarray:
    """Render the scene and return its linear RGB (rows, cols, 3), row 0 at the bottom."""
    from ..core import imageio
    with tempfile.TemporaryDirectory(prefix="pb_render_") as d:
        out = Path(path) if path else Path(d) / "render.exr"
        scene.render.filepath = str(out)
        bpy.ops.render.render(write_still=True)
        px, _ = imageio.read_image(out)
    return np.ascontiguousarray(px[::-1, :, :3])
