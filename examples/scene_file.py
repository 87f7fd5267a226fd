"""Make a small scene file from a Khronos model, to compare and tune with your own command line.

    .venv/bin/python examples/scene_file.py --out out/scene/scene.blend [--glb out/scene/scene.glb]
    ./run cli compare --scene-file out/scene/scene.blend --tune --out out/scene/report
    ./run cli compare --scene-file out/scene/scene.blend --engine eevee --tune --out out/scene/eevee

The scene: Khronos' NormalTangentMirrorTest (``tests/data/gltf``, CC BY 4.0; its material a
Principled BSDF fed by a tangent-space Normal Map node) standing on a floor whose material is
normal-mapped too (``tests/data/ntp/squiggles_ntp_quick.png``, MIT), before a backdrop whose
relief comes from a Bump node (which the converter leaves as it is, and says why); a camera, a
sun and a point lamp. ``--glb`` also exports the same scene as a .glb (lamps and camera
included), which ``compare --scene-file`` reads through Blender's glTF importer.
"""
import argparse
import math
import sys
from pathlib import Path

import bpy
import addon_utils
import mathutils

from perturbed_brdf.blender import runtime

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "tests" / "data" / "gltf" / "NormalTangentMirrorTest.glb"
FLOOR_MAP = ROOT / "tests" / "data" / "ntp" / "squiggles_ntp_quick.png"


def _plane(name: str, size: float, location, rotation_deg=(0.0, 0.0, 0.0)):
    bpy.ops.mesh.primitive_plane_add(size=size, location=location,
                                     rotation=tuple(math.radians(a) for a in rotation_deg))
    ob = bpy.context.active_object
    ob.name = name
    return ob


def _floor_material(repeat: float = 3.0):
    """Principled BSDF + Normal Map node from an image, its UVs repeated by a Mapping node."""
    mat = bpy.data.materials.new("Floor")
    mat.use_nodes = True
    tree = mat.node_tree
    bsdf = tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (0.55, 0.5, 0.42, 1.0)
    bsdf.inputs["Roughness"].default_value = 0.35
    img = bpy.data.images.load(str(FLOOR_MAP))
    img.colorspace_settings.name = "Non-Color"
    img.pack()
    tex = tree.nodes.new("ShaderNodeTexImage")
    tex.image = img
    uv = tree.nodes.new("ShaderNodeTexCoord")
    mapping = tree.nodes.new("ShaderNodeMapping")
    mapping.inputs["Scale"].default_value = (repeat, repeat, 1.0)
    tree.links.new(uv.outputs["UV"], mapping.inputs["Vector"])
    tree.links.new(mapping.outputs["Vector"], tex.inputs["Vector"])
    nm = tree.nodes.new("ShaderNodeNormalMap")
    tree.links.new(tex.outputs["Color"], nm.inputs["Color"])
    tree.links.new(nm.outputs["Normal"], bsdf.inputs["Normal"])
    return mat


def _backdrop_material():
    """Relief from a Bump node over a procedural texture: not a normal map, left as it is."""
    mat = bpy.data.materials.new("Backdrop")
    mat.use_nodes = True
    tree = mat.node_tree
    bsdf = tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (0.3, 0.35, 0.45, 1.0)
    noise = tree.nodes.new("ShaderNodeTexNoise")
    bump = tree.nodes.new("ShaderNodeBump")
    tree.links.new(noise.outputs["Fac"], bump.inputs["Height"])
    tree.links.new(bump.outputs["Normal"], bsdf.inputs["Normal"])
    return mat


def build(glb: Path = MODEL) -> bpy.types.Scene:
    """The example scene in the current (emptied) Blender session, around the model ``glb``."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable("io_scene_gltf2", default_set=True)
    bpy.ops.import_scene.gltf(filepath=str(glb))
    scene = bpy.context.scene
    model = next(o for o in scene.objects if o.type == "MESH")
    bpy.context.view_layer.update()
    corners = [model.matrix_world @ mathutils.Vector(c) for c in model.bound_box]
    low = min(c.z for c in corners)
    back = max(c.y for c in corners)
    floor = _plane("Floor", 8.0, (0.0, 0.0, low - 0.02))
    floor.data.materials.append(_floor_material())
    backdrop = _plane("Backdrop", 8.0, (0.0, back + 1.5, low + 3.0), (90.0, 0.0, 0.0))
    backdrop.data.materials.append(_backdrop_material())

    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.lens = 40.0
    scene.collection.objects.link(cam)
    cam.location = (0.6, -6.5, 1.4)
    direction = mathutils.Vector((0.0, 0.0, 0.2)) - cam.location
    cam.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy, sun.data.angle = 2.5, math.radians(1.0)
    sun.rotation_euler = mathutils.Vector((0.45, -0.75, 0.6)).to_track_quat("Z", "Y").to_euler()
    point = bpy.data.objects.new("Point", bpy.data.lights.new("Point", "POINT"))
    point.data.energy, point.data.shadow_soft_size = 150.0, 0.1
    point.location = (-1.8, -2.5, 2.2)
    for o in (sun, point):
        scene.collection.objects.link(o)
    world = bpy.data.worlds.new("World")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.02, 0.02, 0.025, 1.0)
    scene.world = world
    scene.render.engine = "CYCLES"
    scene.render.resolution_x, scene.render.resolution_y = 640, 480
    scene.cycles.samples = 128
    return scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/scene/scene.blend", help="the .blend to write")
    ap.add_argument("--glb", help="also export the scene as this .glb")
    ap.add_argument("--model", type=Path, default=MODEL,
                    help=f"the glTF model (.glb) at the scene's centre (default {MODEL.relative_to(ROOT)})")
    args = ap.parse_args()
    if not args.model.is_file():  # one line, exit 2, nothing written
        print(f"scene_file.py: --model {args.model}: no such file", file=sys.stderr)
        sys.exit(2)
    out = Path(args.out).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    build(args.model)
    bpy.context.preferences.filepaths.save_version = 0
    bpy.ops.wm.save_as_mainfile(filepath=str(out), compress=True)
    print(f"wrote {out}")
    if args.glb:
        glb = Path(args.glb).resolve()
        bpy.ops.export_scene.gltf(filepath=str(glb), export_format="GLB", export_cameras=True,
                                  export_lights=True, export_apply=True)
        print(f"wrote {glb}")
        runtime.leave_after_gltf_export()  # Blender 4.2 would crash at exit (its files are whole)


if __name__ == "__main__":
    main()
