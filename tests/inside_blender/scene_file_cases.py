"""Scene files for ``tests/test_scene_file.py``, and the checks it runs inside Blender.

The scene is the example's (``examples/scene_file.py``: a Khronos model, a normal-mapped floor
and a backdrop the converter leaves as it is). The independent attribution is ray casting:
Blender's BVH (``Scene.ray_cast``) from the camera through every pixel centre, the face hit
giving the slot and so the material, with no render and no code of the comparison's.
"""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import bpy
import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def _example():
    spec = importlib.util.spec_from_file_location("scene_file_example", ROOT / "examples" / "scene_file.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def build(blend: str, glb: str) -> dict:
    """The example scene saved as ``blend`` and exported as ``glb``."""
    _example().build()
    bpy.context.preferences.filepaths.save_version = 0
    bpy.ops.wm.save_as_mainfile(filepath=blend, compress=True)
    bpy.ops.export_scene.gltf(filepath=glb, export_format="GLB", export_cameras=True, export_lights=True)
    return {"materials": sorted(m.name for m in bpy.data.materials if m.users)}


def _open(path: str):
    if path.endswith(".blend"):
        bpy.ops.wm.open_mainfile(filepath=path)
    else:
        import addon_utils
        bpy.ops.wm.read_factory_settings(use_empty=True)
        addon_utils.enable("io_scene_gltf2", default_set=True)
        bpy.ops.import_scene.gltf(filepath=path)
    return bpy.context.scene


def ray_cast_ids(path: str, width: int, height: int, out: str) -> list[str]:
    """The material each pixel centre shows, by ray casting from the scene's camera: writes
    ``out`` (.npy, rows top first, 0 for none) and returns the names (number k is names[k-1])."""
    scene = _open(path)
    cam = scene.camera
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    dg = bpy.context.evaluated_depsgraph_get()
    frame = [cam.matrix_world @ v for v in cam.data.view_frame(scene=scene)]  # tr, br, bl, tl
    tr, br, bl, tl = frame
    origin = cam.matrix_world.translation
    names: list[str] = []
    ids = np.zeros((height, width), np.int32)
    for r in range(height):
        fy = (r + 0.5) / height  # row 0 at the top
        left, right = tl.lerp(bl, fy), tr.lerp(br, fy)
        for c in range(width):
            p = left.lerp(right, (c + 0.5) / width)
            hit, _, _, face, ob, _ = scene.ray_cast(dg, origin, (p - origin).normalized())
            if not hit:
                continue
            ev = ob.evaluated_get(dg)
            slot = ev.data.polygons[face].material_index
            mat = ob.material_slots[slot].material if slot < len(ob.material_slots) else None
            if mat is None:
                continue
            if mat.name not in names:
                names.append(mat.name)
            ids[r, c] = names.index(mat.name) + 1
    np.save(out, ids)
    return names


def rerender(blend: str, out: str, settings: dict) -> dict:
    """Reopen ``blend`` (the tuned file), render it with the comparison's settings (as the report
    recorded them) and write ``out``; returns what the materials of its slots are."""
    from perturbed_brdf.harness import scene_file as sf
    scene = sf.open_scene(Path(blend))
    sf.ensure_registered()
    sf.prepare(scene, camera=settings["camera"], frame=settings["frame"], resolution=settings["resolution"],
               samples=settings["samples"], threads=2)
    scene.cycles.shading_system = True
    scene.render.filepath = out
    bpy.ops.render.render(write_still=True)
    return {"slots": sorted({sl.material.name for o in scene.objects if o.type == "MESH"
                             for sl in o.material_slots if sl.material}),
            "resolution": [scene.render.resolution_x, scene.render.resolution_y]}


def material_state(path: str, name: str) -> str:
    """A material's node tree as JSON: every node's type and unlinked input values, every link."""
    _open(path)
    mat = bpy.data.materials[name]
    tree = mat.node_tree
    nodes = {}
    for n in tree.nodes:
        vals = {}
        for s in n.inputs:
            if not s.is_linked and hasattr(s, "default_value"):
                v = s.default_value
                vals[s.identifier] = [round(float(x), 6) for x in v] if hasattr(v, "__len__") else \
                    (round(float(v), 6) if isinstance(v, (int, float)) else str(v))
        nodes[n.name] = {"type": n.bl_idname, "inputs": vals}
    links = sorted(f"{lk.from_node.name}.{lk.from_socket.identifier}->{lk.to_node.name}.{lk.to_socket.identifier}"
                   for lk in tree.links)
    return json.dumps({"nodes": nodes, "links": links, "users": [o.name for o in bpy.data.objects
                                                                 if any(s.material == mat for s in o.material_slots)]},
                      sort_keys=True)


def render_settings(path: str) -> dict:
    """What a file says of its renders: engine, size, samples, filter, camera, frame, output."""
    scene = _open(path)
    r, c = scene.render, scene.cycles
    return {"engine": r.engine, "size": [r.resolution_x, r.resolution_y, r.resolution_percentage],
            "samples": c.samples, "osl": bool(c.shading_system), "device": c.device, "seed": c.seed,
            "denoise": bool(c.use_denoising), "adaptive": bool(c.use_adaptive_sampling),
            "filter": [c.pixel_filter_type, round(c.filter_width, 6)], "bounces": c.max_bounces,
            "camera": scene.camera.name if scene.camera else None, "frame": scene.frame_current,
            "format": r.image_settings.file_format, "threads_mode": r.threads_mode,
            "world": scene.world.name if scene.world else None,
            "lamps": sorted(o.name for o in scene.objects if o.type == "LIGHT")}


def build_unconvertible(blend: str) -> None:
    """A plane whose material is a Diffuse BSDF (nothing to convert), a camera and a sun."""
    import math
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    mat = bpy.data.materials.new("Plain")
    mat.use_nodes = True
    tree = mat.node_tree
    tree.nodes.remove(tree.nodes["Principled BSDF"])
    diffuse = tree.nodes.new("ShaderNodeBsdfDiffuse")
    tree.links.new(diffuse.outputs[0], tree.nodes["Material Output"].inputs["Surface"])
    bpy.context.active_object.data.materials.append(mat)
    scene = bpy.context.scene
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(cam)
    cam.location, cam.rotation_euler = (0.0, -3.0, 2.0), (math.radians(55), 0.0, 0.0)
    scene.camera = cam
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    scene.collection.objects.link(sun)
    bpy.ops.wm.save_as_mainfile(filepath=blend)


def tuned_record(path: str) -> str:
    """The tuned file's own record of its choices (the scene property compare --tune writes)."""
    import bpy
    from perturbed_brdf.jobs.compare_worker import TUNE_RECORD
    bpy.ops.wm.open_mainfile(filepath=path)
    return bpy.context.scene[TUNE_RECORD]


def display_of(blend: str, exr: str, out: str) -> dict:
    """The linear render ``exr`` as the file ``blend`` shows it, by another of Blender's paths:
    loaded as an image (scene-linear) and saved with the file's own view settings, 8-bit PNG."""
    scene = _open(blend)
    img = bpy.data.images.load(exr)
    s = scene.render.image_settings
    s.file_format, s.color_mode, s.color_depth = "PNG", "RGB", "8"
    scene.render.dither_intensity = 0.0
    img.save_render(filepath=out, scene=scene)
    return {"view_transform": scene.view_settings.view_transform, "look": scene.view_settings.look}


def eevee_render(blend: str, out: str, width: int, height: int, samples: int) -> dict:
    """``blend`` rendered in EEVEE as saved, but for the size, the anti-aliasing samples and a
    linear EXR (set here by hand, not by the add-on's ``prepare``); returns the file's EEVEE
    shadow setting and, per material in a mesh slot, whether it has an OSL Script node and an
    EEVEE-only Material Output."""
    from perturbed_brdf.blender import runtime
    scene = _open(blend)
    r = scene.render
    r.engine = runtime.eevee_engine()
    scene.eevee.taa_render_samples = samples
    _render_linear(scene, out, width, height)
    return {"shadows": bool(scene.eevee.use_shadows),
            "materials": _materials(scene, lambda n: n.bl_idname == "ShaderNodeOutputMaterial" and n.target == "EEVEE",
                                    "eevee_output")}


def _render_linear(scene, out: str, width: int, height: int) -> None:
    """Render ``scene`` as saved but for the size and a linear EXR at ``out`` (no view transform,
    look, exposure or curves; no compositing)."""
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = width, height, 100
    scene.view_settings.view_transform, scene.view_settings.look = "Standard", "None"
    scene.view_settings.exposure, scene.view_settings.gamma = 0.0, 1.0
    scene.view_settings.use_curve_mapping = False
    s = r.image_settings
    s.file_format, s.color_depth, s.color_mode = "OPEN_EXR", "32", "RGB"
    r.use_compositing = r.use_sequencer = False
    r.filepath = out
    bpy.ops.render.render(write_still=True)


def _materials(scene, has, key: str) -> dict:
    """Per material in a mesh slot: whether it has an OSL Script node, and (``key``) a node
    for which ``has`` is true."""
    return {sl.material.name: {"script": any(n.bl_idname == "ShaderNodeScript" for n in sl.material.node_tree.nodes),
                               key: any(has(n) for n in sl.material.node_tree.nodes)}
            for o in scene.objects if o.type == "MESH" for sl in o.material_slots if sl.material}


def svm_render(blend: str, out: str, width: int, height: int, samples: int) -> dict:
    """``blend`` rendered in Cycles SVM on the CPU as saved (lamps, world, bounces, pixel
    filter), but for the size, ``samples`` with seed 0, no denoising or adaptive sampling, and a
    linear EXR (set here by hand, not by the add-on's ``prepare``); returns, per material in a
    mesh slot, whether it has an OSL Script node and Cycles' shadowed surface."""
    from perturbed_brdf.blender import material, shadowed_surface
    scene = _open(blend)
    r, c = scene.render, scene.cycles
    r.engine = "CYCLES"
    c.device, c.shading_system, c.samples, c.seed = "CPU", False, samples, 0
    c.use_adaptive_sampling = c.use_denoising = False
    _render_linear(scene, out, width, height)
    return {"materials": _materials(scene, lambda n: n.get(material.ROLE) == shadowed_surface.CYCLES_ROLE,
                                    "cycles_surface")}


#: Auto's twin (the default layout asked for, every choice Auto), classic's, and the twin Auto
#: made before it read an integer map itself (cos_dxdy renormalized: the power check).
AUTO_ROWS = ({"name": "classic", "method": "classic", "sine_g": "exact", "sine_dg": "exact"},
             {"name": "auto", "method": "exact", "sine_g": "AUTO", "sine_dg": "AUTO", "layout": "cos_dxdy",
              "filtered": "AUTO"},
             {"name": "float", "method": "exact", "sine_g": "exact", "sine_dg": "map", "layout": "cos_dxdy",
              "filtered": "renormalize"})


def auto_in_eevee(models: list[str], work: str, width: int, height: int, samples: int) -> dict:
    """Per model (the example scene built around it): its materials converted as ``AUTO_ROWS``
    for EEVEE (node twins), rendered in EEVEE; per material the display errors of auto and
    float against classic, and auto's record (layout, Filtered, the image it reads, the normal
    map's own name)."""
    from perturbed_brdf.blender import material, runtime
    from perturbed_brdf.harness import scene_file as sf, scene_file_levels as levels
    out = {}
    for model in models:
        d = Path(work) / Path(model).stem
        d.mkdir(parents=True)
        scene = _example().build(Path(model))
        sf.ensure_registered()
        rec = sf.convert_all(scene, list(AUTO_ROWS), d / "maps", "eevee")
        assert not rec["failed"], rec["failed"]
        sf.prepare(scene, resolution=(width, height), samples=samples, threads=2)
        scene.eevee.taa_render_samples = samples
        ids = levels.material_ids(scene, d)
        scene.render.engine = runtime.eevee_engine()
        rows = {r["name"]: rec["twins"][r["name"]] for r in AUTO_ROWS}
        chosen = {}
        for m, t in rec["twins"]["auto"].items():
            r = json.loads(bpy.data.materials[t][material.RECORD])
            chosen[m] = {"layout": r["layout"], "filtered": r["filtered"],
                         "reads": r["converted"]["offset_map"], "normal_map": r["converted"]["normal_image"]}
        out[Path(model).stem] = {"levels": levels.against(scene, rows, "classic", rec["converted"], ids, d, "eevee"),
                                 "chosen": chosen}
    return out
