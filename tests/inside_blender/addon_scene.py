"""The scene every end-to-end add-on test starts from: a 96x96 float height image, a plane
filling an orthographic top view at one pixel per texel, the add-on registered."""
import bpy
import numpy as np

import perturbed_brdf
from perturbed_brdf.harness import scene as sc

N = 96


def bumps_scene(out: str):
    """(scene, plane, the add-on's settings) with the bake's inputs set, writing into ``out``."""
    perturbed_brdf.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    y, x = (np.mgrid[0:N, 0:N] + 0.5) / N
    h = 0.5 + 0.35 * np.sin(2 * np.pi * 3 * x) * np.sin(2 * np.pi * 2 * y)
    img = sc.float_image("bumps", np.repeat(h[..., None], 3, -1))
    s = scene.perturbed_brdf
    s.source_kind, s.image, s.source, s.strength = "IMAGE", img, "height", 6.0
    s.layout, s.format, s.output_dir = "cos_sin_tilt", "exr", out
    s.exponent = 60.0
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    plane = bpy.context.active_object
    sc.ortho_camera(scene, location=(0, 0, 5), rotation_deg=(0, 0, 0), scale=2.0)
    scene.render.resolution_x = scene.render.resolution_y = N
    scene.render.resolution_percentage = 100
    return scene, plane, s


def exact_cycles(scene) -> None:
    """One sample at the pixel centre, no bounces, linear float output: renders to compare."""
    c = scene.cycles
    c.samples = 1
    c.use_denoising = False
    c.use_adaptive_sampling = False
    c.pixel_filter_type = "BOX"
    c.filter_width = 0.01
    c.max_bounces = 0
    scene.view_settings.view_transform = "Standard"
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
