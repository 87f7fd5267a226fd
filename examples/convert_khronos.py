"""Convert a real asset's textured material, headless, and render it beside the original.

    .venv/bin/python examples/convert_khronos.py --out out/convert

Imports the Khronos NormalTangentMirrorTest model (``tests/data/gltf``, CC BY 4.0) with
Blender's bundled glTF importer, lights it with a sun and a point lamp, renders its own
Principled BSDF material, runs **Convert Materials** (the add-on's operator, as the panel's
button does: the exact method, the lamps wired), renders the converted material, and writes
``convert.png`` (original left, converted right; the README shows it) and ``convert.blend``
(both materials inside: *Use Original* switches back).
"""
import argparse
from pathlib import Path

import bpy
import addon_utils  # noqa: E402 - importable once bpy is
import mathutils
import numpy as np

import perturbed_brdf
from perturbed_brdf.core import imageio
from perturbed_brdf.harness import scene as sc

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/convert")
    ap.add_argument("--size", type=int, default=320)
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--model", default=str(ROOT / "tests" / "data" / "gltf" / "NormalTangentMirrorTest.glb"))
    args = ap.parse_args()
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)

    perturbed_brdf.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable("io_scene_gltf2", default_set=True)
    bpy.ops.import_scene.gltf(filepath=args.model)
    scene = bpy.context.scene
    sc.cycles_settings(scene, osl=False, samples=args.samples, width=args.size, height=args.size,
                       filter_width=1.5)
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.view_settings.view_transform = "Standard"
    ob = next(o for o in scene.objects if o.type == "MESH")
    sc.ortho_camera(scene, location=(0.0, -8.0, 0.0), rotation_deg=(90, 0, 0), scale=1.05 * max(ob.dimensions))
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy, sun.data.angle = 2.5, 0.0
    sun.rotation_euler = mathutils.Vector((0.45, -0.75, 0.5)).normalized().to_track_quat("Z", "Y").to_euler()
    point = bpy.data.objects.new("Point", bpy.data.lights.new("Point", "POINT"))
    point.data.energy, point.data.shadow_soft_size, point.location = 120.0, 0.0, (-1.2, -2.0, 1.4)
    for o in (sun, point):
        scene.collection.objects.link(o)

    original = sc.render(scene, out / "original.exr")

    # Convert Materials: what the panel's button does, here on the model alone.
    s = scene.perturbed_brdf
    s.method, s.output_dir = "exact", str(out)
    assert bpy.ops.perturbed_brdf.convert_materials(object_names=ob.name, lights="Sun,Point") == {"FINISHED"}
    converted = sc.render(scene, out / "converted.exr")
    bpy.ops.wm.save_as_mainfile(filepath=str(out / "convert.blend"))

    def srgb(x):
        x = np.clip(x, 0.0, 1.0)
        return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    gap = np.ones((args.size, 8, 3))
    side = np.concatenate([srgb(original), gap, srgb(converted)], axis=1)[::-1]  # file rows: top first
    imageio.write_image(out / "convert.png", side.astype(np.float32), "png8")
    print(f"wrote {out / 'convert.png'} (original | converted) and {out / 'convert.blend'}")


if __name__ == "__main__":
    main()
