"""The artist's three steps, headless: bake an offset map, create the material, wire the lamps.

    .venv/bin/python examples/addon_walkthrough.py --out out/walkthrough

Writes ``walkthrough.blend`` (self-contained: shader text and maps packed) and
``walkthrough.png`` (the render, Cycles on the CPU; the README shows it). This is what the
panel's three buttons do; a pipeline script sets the same ``scene.perturbed_brdf`` properties.

It uses only ``bpy`` and the add-on's operators: the installed extension when it is enabled
(the README's headless snippet, in the same process), else the add-on of this clone.
"""
import argparse
import math
from pathlib import Path

import bpy
import numpy as np

EXTENSION = "bl_ext.user_default.perturbed_brdf"


def use_the_add_on() -> str:
    """The installed extension when it is enabled, else this clone's add-on (registered here);
    which one, for the last line."""
    if EXTENSION in bpy.context.preferences.addons:
        return f"the installed extension {EXTENSION}"
    import perturbed_brdf
    perturbed_brdf.register()
    return f"this clone's add-on ({Path(perturbed_brdf.__file__).parent})"


def empty_scene() -> bpy.types.Scene:
    """The open scene emptied (not read_factory_settings: that would disable the extension)."""
    for ob in list(bpy.data.objects):
        bpy.data.objects.remove(ob)
    scene = bpy.context.scene
    scene.world = None  # no ambient: the lamps' light only
    return scene


def height_image(n: int = 512) -> bpy.types.Image:
    """A height image made in Blender (generated, so it is baked from its pixels): rings + bumps."""
    y, x = (np.mgrid[0:n, 0:n] + 0.5) / n
    r = np.hypot(x - 0.5, y - 0.5)
    h = 0.5 + 0.3 * np.cos(60 * r) * np.exp(-3 * r) + 0.1 * np.sin(2 * np.pi * 8 * x) * np.sin(2 * np.pi * 8 * y)
    rgba = np.ones((n, n, 4), np.float32)
    rgba[..., :3] = h[..., None]
    img = bpy.data.images.new("rings", n, n, alpha=True, float_buffer=True)
    img.colorspace_settings.name = "Non-Color"
    img.pixels.foreach_set(rgba.ravel())
    img.pack()  # generated pixels would be lost on save
    return img


def camera(scene) -> None:
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.type, cam.data.ortho_scale = "ORTHO", 2.4
    scene.collection.objects.link(cam)
    cam.location, cam.rotation_euler = (0, -3.2, 3.4), (math.radians(43), 0, 0)
    scene.camera = cam


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/walkthrough")
    ap.add_argument("--size", type=int, default=384)
    args = ap.parse_args()
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    which = use_the_add_on()
    scene = empty_scene()
    scene.render.engine = "CYCLES"  # before Create Material: its Auto backend builds for this engine
    scene.cycles.device, scene.cycles.samples, scene.cycles.use_denoising = "CPU", 16, False

    # Step 1: Bake Offset Map.
    s = scene.perturbed_brdf
    s.source_kind, s.image, s.source, s.strength = "IMAGE", height_image(), "height", 24.0
    s.layout, s.format, s.output_dir = "cos_sin_tilt", "exr", str(out)
    bpy.ops.perturbed_brdf.bake_offset_map()

    # Step 2: Create Material on a plane (method exact: equals normal mapping, no sin g).
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    plane = bpy.context.active_object
    s.method, s.exponent = "exact", 40.0
    s.diffuse_color, s.specular_color = (0.55, 0.35, 0.2), (1.0, 0.95, 0.9)
    bpy.ops.perturbed_brdf.create_material(object_name=plane.name)

    # Step 3: Wire Lights: a low sun (W/m^2) and a warm point lamp (W), lit as Blender lights them.
    bpy.ops.object.light_add(type="SUN", rotation=(math.radians(55), 0, math.radians(30)))
    sun = bpy.context.active_object
    sun.data.energy = 3.5
    bpy.ops.object.light_add(type="POINT", location=(-0.8, 0.9, 0.9))
    lamp = bpy.context.active_object
    lamp.data.energy, lamp.data.color = 30.0, (1.0, 0.8, 0.6)
    bpy.ops.perturbed_brdf.wire_lights(object_name=plane.name, lights=f"{sun.name},{lamp.name}")

    camera(scene)
    scene.render.resolution_x = scene.render.resolution_y = args.size
    scene.view_settings.view_transform = "Standard"
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(out / "walkthrough.png")
    bpy.ops.render.render(write_still=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(out / "walkthrough.blend"))
    print(f"wrote {out / 'walkthrough.png'} and {out / 'walkthrough.blend'} with {which}")


if __name__ == "__main__":
    main()
