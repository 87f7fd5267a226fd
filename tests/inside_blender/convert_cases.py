"""Convert Materials on real assets, run inside Blender by ``tests/test_convert.py``.

The assets are the Khronos normal-mapping test models (``tests/data/gltf``, CC BY 4.0)
imported with Blender's bundled glTF importer, and small materials built here for the cases
the converter must refuse. The independent reference is Cycles' own Diffuse BSDF fed by the
asset's own base-colour and metallic textures (Blender's Mix node) and its own Normal Map
node: our converted classic material, diffuse only, must give the same pixels.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import bpy
import mathutils
import numpy as np

import perturbed_brdf
from perturbed_brdf.blender import convert, material, wiring

from .artist_scene import compare, exact_cycles, lamp, native_sum, render

DATA = Path(__file__).resolve().parents[1] / "data" / "gltf"
N = 128


def _toward(ob, direction) -> None:
    """Point a sun's +z (towards the sun) along ``direction``."""
    ob.rotation_euler = mathutils.Vector(direction).normalized().to_track_quat("Z", "Y").to_euler()


def khronos(model: str, out: str, scale=(1.0, 1.0, 1.0), shadows: bool = False):
    """(scene, the mesh, settings): the model imported, seen from the front (-y), a sun and a
    point lamp (sharp, no shadows: node materials cannot trace them), settings to convert."""
    import addon_utils
    perturbed_brdf.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable("io_scene_gltf2", default_set=True)
    bpy.ops.import_scene.gltf(filepath=str(DATA / f"{model}.glb"))
    scene = bpy.context.scene
    exact_cycles(scene, N)
    ob = next(o for o in scene.objects if o.type == "MESH")
    ob.scale = scale
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.type, cam.data.ortho_scale = "ORTHO", 3.0 * max(scale[0], scale[2])
    cam.location, cam.rotation_euler = (0.0, -8.0, 0.0), (math.radians(90), 0.0, 0.0)
    scene.collection.objects.link(cam)
    scene.camera = cam
    sun = lamp("SUN", energy=2.5, name="Sun")
    _toward(sun, (0.45, -0.75, 0.5))
    point = lamp("POINT", (-1.2, -2.0, 1.4), energy=120.0, name="Point")
    for o in (sun, point):
        o.data.use_shadow = shadows
    s = scene.perturbed_brdf
    s.output_dir, s.format, s.layout = out, "exr", "cos_sin_tilt"
    s.method, s.ambient, s.world_ambient = "classic", 0.0, False
    return scene, ob, s


def native_diffuse(mat: bpy.types.Material) -> bpy.types.Material:
    """Cycles' Diffuse BSDF in place of the Principled BSDF, fed base colour x (1 - metallic)
    through Blender's own Mix node from the material's own textures and its own Normal Map node."""
    ref = mat.copy()
    ref.name = f"native {mat.name}"
    t = ref.node_tree
    p = next(n for n in t.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    d = t.nodes.new("ShaderNodeBsdfDiffuse")
    mix = t.nodes.new("ShaderNodeMix")
    mix.data_type, mix.blend_type, mix.clamp_factor = "RGBA", "MULTIPLY", False
    ins = {s.identifier: s for s in mix.inputs}
    ins["Factor_Float"].default_value = 1.0
    inv = t.nodes.new("ShaderNodeMath")
    inv.operation = "SUBTRACT"
    inv.inputs[0].default_value = 1.0
    for sock, target in ((p.inputs["Base Color"], ins["A_Color"]), (p.inputs["Metallic"], inv.inputs[1]),
                         (p.inputs["Normal"], d.inputs["Normal"])):
        if sock.is_linked:
            t.links.new(sock.links[0].from_socket, target)
        elif hasattr(target, "default_value"):
            target.default_value = sock.default_value
    gray = t.nodes.new("ShaderNodeCombineColor")
    for k in range(3):
        t.links.new(inv.outputs[0], gray.inputs[k])
    t.links.new(gray.outputs[0], ins["B_Color"])
    t.links.new(next(s for s in mix.outputs if s.identifier == "Result_Color"), d.inputs["Color"])
    out = next(n for n in t.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    t.links.new(d.outputs["BSDF"], out.inputs["Surface"])
    t.nodes.remove(p)
    return ref


def diffuse_only(twin: bpy.types.Material) -> None:
    """Our side of the diffuse comparison: specular black on every lamp node."""
    for n in wiring.managed(twin.node_tree, "lamp"):
        sock = n.inputs["SpecularColor"]
        for link in list(sock.links):
            twin.node_tree.links.remove(link)
        sock.default_value = (0.0, 0.0, 0.0, 1.0)


def khronos_diffuse(model: str, backend: str, out: str, scale=(1.0, 1.0, 1.0), shadows: bool = False,
                    strength: float = 1.0, method: str = "classic") -> dict:
    """Convert (``method``, ``backend``), then ours diffuse-only against ``native_diffuse``;
    the model's Normal Map node set to ``strength`` first."""
    scene, ob, s = khronos(model, out, scale, shadows)
    s.method = method
    original = ob.material_slots[0].material
    next(n for n in original.node_tree.nodes if n.bl_idname == "ShaderNodeNormalMap").inputs["Strength"].default_value = strength
    ref = native_diffuse(original)
    s.backend = backend
    bpy.context.view_layer.objects.active = ob
    r = bpy.ops.perturbed_brdf.convert_materials(object_names=ob.name, lights="Sun,Point")
    twin = ob.material_slots[0].material
    diffuse_only(twin)
    scene.cycles.shading_system = backend == "osl"
    got = render(scene, f"{out}/ours_{backend}.exr")
    ob.material_slots[0].material = ref
    scene.cycles.shading_system = False
    lamps = [scene.objects["Sun"], scene.objects["Point"]]
    want = native_sum(scene, lamps, f"{out}/native.exr")
    where = want.max(-1) > 0.0
    rec = json.loads(twin[material.RECORD])
    return {"r": list(r), "twin": twin.name, "original": original.name, "cmp": compare(got, want, where),
            "record": rec[convert.CONVERTED], "lamps": rec.get("lamps"), "object_scale": rec.get("object_scale")}


def khronos_diffuse_methods(model: str, backend: str, out: str, scale, methods) -> dict:
    """``khronos_diffuse`` for each of ``methods`` in this one process (the file read afresh for
    each: one Blender start-up for all)."""
    return {m: khronos_diffuse(model, backend, f"{out}/{m}", scale, False, 1.0, m) for m in methods}


# ------------------------------------------------------------------ textures that vary

def _image(name: str, values: np.ndarray) -> bpy.types.Image:
    """A Non-Color float image from (rows, cols) values, row 0 at the bottom, packed."""
    h, w = values.shape
    img = bpy.data.images.new(name, w, h, float_buffer=True)
    img.colorspace_settings.name = "Non-Color"
    px = np.ones((h, w, 4), np.float32)
    px[..., :3] = values[..., None]
    img.pixels.foreach_set(px.ravel())
    img.pack()
    return img


def normal_mapped(tree, bsdf, size: int) -> None:
    """Feed ``bsdf``'s Normal from a packed wavy tangent-space normal map of ``size`` texels
    through a Normal Map node: what Convert Materials converts."""
    y, x = (np.mgrid[0:size, 0:size] + 0.5) / size
    n = np.stack([0.25 * np.sin(9 * x), 0.2 * np.cos(7 * y), np.ones_like(x)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    nimg = bpy.data.images.new("normals", size, size, float_buffer=True)
    nimg.colorspace_settings.name = "Non-Color"
    nimg.pixels.foreach_set(np.concatenate([(n + 1) / 2, np.ones((size, size, 1))], -1).astype(np.float32).ravel())
    nimg.pack()
    ntex = tree.nodes.new("ShaderNodeTexImage")
    ntex.image = nimg
    nm = tree.nodes.new("ShaderNodeNormalMap")
    tree.links.new(ntex.outputs["Color"], nm.inputs["Color"])
    tree.links.new(nm.outputs["Normal"], bsdf.inputs["Normal"])


def checker_plane(out: str, which: str, mode: str) -> dict:
    """A plane whose Principled BSDF has a normal map and a 4 x 4 checker of ``which``
    (Roughness or Metallic: 0.25 / 0.75) in ``mode`` 'checker', or the constant 0.25 or 0.75
    ('low' / 'high'); converted (exact, OSL) and rendered with specular, one texel per 16 px."""
    perturbed_brdf.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    exact_cycles(scene, N)
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    ob = bpy.context.active_object
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.type, cam.data.ortho_scale = "ORTHO", 2.0
    cam.location = (0.0, 0.0, 5.0)
    scene.collection.objects.link(cam)
    scene.camera = cam
    sun = lamp("SUN", energy=3.0, name="Sun")
    _toward(sun, (0.15, -0.1, 1.0))
    mat = bpy.data.materials.new("Checker")
    if mat.node_tree is None:
        mat.use_nodes = True
    t = mat.node_tree
    p = next(n for n in t.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    p.inputs["Base Color"].default_value = (0.6, 0.5, 0.4, 1.0)
    p.inputs["Roughness"].default_value = 0.5
    normal_mapped(t, p, 64)
    cells = ((np.arange(4)[:, None] + np.arange(4)[None, :]) % 2).astype(np.float32)
    if mode == "checker":
        tex = t.nodes.new("ShaderNodeTexImage")
        tex.image, tex.interpolation = _image("cells", 0.25 + 0.5 * cells), "Closest"
        t.links.new(tex.outputs["Color"], p.inputs[which])
    else:
        p.inputs[which].default_value = 0.25 if mode == "low" else 0.75
    ob.data.materials.append(mat)
    s = scene.perturbed_brdf
    s.output_dir, s.method, s.backend, s.ambient, s.world_ambient = out, "exact", "osl", 0.0, False
    r = bpy.ops.perturbed_brdf.convert_materials(object_names=ob.name, lights="Sun")
    scene.render.resolution_x = scene.render.resolution_y = 64
    px = render(scene, f"{out}/{which}_{mode}.exr")
    return {"r": list(r), "px": px.round(7).tolist(),
            "textured": json.loads(ob.active_material[material.RECORD])[convert.CONVERTED]["textured"]}


# ------------------------------------------------------------------ keeping what the artist made

def snapshot(mat: bpy.types.Material) -> dict:
    """Everything of a node tree an edit could change: nodes (type, name, properties, input
    values, image), links."""
    def val(s):
        v = getattr(s, "default_value", None)
        return [round(float(x), 7) for x in v] if hasattr(v, "__len__") else (round(float(v), 7) if v is not None else None)
    t = mat.node_tree
    nodes = {}
    for n in t.nodes:
        props = {k: str(getattr(n, k)) for k in ("space", "uv_map", "interpolation", "extension", "operation",
                                                 "blend_type", "data_type", "mute") if hasattr(n, k)}
        nodes[n.name] = {"type": n.bl_idname, "props": props, "location": [round(x, 3) for x in n.location],
                         "inputs": [val(s) for s in n.inputs],
                         "image": n.image.name if getattr(n, "image", None) else None,
                         "tree": n.node_tree.name if getattr(n, "node_tree", None) else None}
    links = sorted((lk.from_node.name, lk.from_socket.identifier, lk.to_node.name, lk.to_socket.identifier)
                   for lk in t.links)
    return {"nodes": nodes, "links": links, "props": {k: str(v) for k, v in mat.items()
                                                      if k not in ("perturbed_brdf_original",)}}


def round_trip(out: str, backend: str) -> dict:
    """Two objects sharing the model's material, a second slot with a material that cannot be
    converted; convert, switch, save, reopen."""
    scene, ob, s = khronos("NormalTangentMirrorTest", out, shadows=False)
    original = ob.material_slots[0].material
    before = snapshot(original)
    plain = bpy.data.materials.new("Plain")  # a Principled BSDF with no normal map
    if plain.node_tree is None:
        plain.use_nodes = True
    ob.data.materials.append(plain)
    plain_before = snapshot(plain)
    copy = ob.copy()  # a second object sharing the mesh and so the materials
    copy.location.x += 3.0
    scene.collection.objects.link(copy)
    for o in scene.objects:
        o.select_set(o in (ob, copy))
    s.method, s.backend = "exact", backend
    n_mats = len(bpy.data.materials)
    r = bpy.ops.perturbed_brdf.convert_materials(lights="Sun,Point")
    twins = [m.name for m in bpy.data.materials if convert.CONVERTED in json.loads(m.get(material.RECORD, "{}"))]
    slots = {o.name: [sl.material.name for sl in o.material_slots] for o in (ob, copy)}
    scene.cycles.shading_system = backend == "osl"
    converted = render(scene, f"{out}/converted.exr")
    r_orig = bpy.ops.perturbed_brdf.use_material(which="original")
    orig_slots = [sl.material.name for sl in ob.material_slots]
    as_original = render(scene, f"{out}/as_original.exr")
    r_back = bpy.ops.perturbed_brdf.use_material(which="perturbed")
    back = render(scene, f"{out}/back.exr")
    r_orig2 = bpy.ops.perturbed_brdf.use_material(which="original")
    after = snapshot(original)
    bpy.ops.perturbed_brdf.use_material(which="perturbed")
    path = f"{out}/converted.blend"
    name, obs = original.name, (ob.name, copy.name)  # the references die with the reopened file
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    kept = bpy.data.materials.get(name)
    scene = bpy.context.scene
    reopened = render(scene, f"{out}/reopened.exr")
    for o in scene.objects:  # a file saved with its lamp selected: the selection holds no mesh
        o.select_set(o.type == "LIGHT")
    bpy.ops.perturbed_brdf.use_material(which="original")  # the selection (the lamp) decides: no slot
    selected = {n: [sl.material.name for sl in scene.objects[n].material_slots] for n in obs}
    r_named = bpy.ops.perturbed_brdf.use_material(which="original", object_names=obs[1])  # its mesh is shared
    named = {n: [sl.material.name for sl in scene.objects[n].material_slots] for n in obs}
    try:
        r_missing = bpy.ops.perturbed_brdf.use_material(which="perturbed", object_names="NoSuchObject")
    except RuntimeError as e:  # an ERROR report, as a script sees it
        r_missing = [str(e).strip()]
    return {"r": [list(r), list(r_orig), list(r_back), list(r_orig2), list(r_named)], "twins": twins, "slots": slots,
            "named": named, "selected": selected, "r_missing": list(r_missing),
            "orig_slots": orig_slots, "n_new": len(bpy.data.materials) - n_mats,
            "same_tree": before == after, "plain_same": plain_before == snapshot(bpy.data.materials["Plain"]),
            "kept_same": kept is not None and snapshot(kept) == before,
            "converted_vs_back": float(np.abs(converted - back).max()),
            "converted_vs_reopened": float(np.abs(converted - reopened).max()),
            "converted_vs_original": float(np.abs(converted - as_original).mean()),
            "path": path, "converted": f"{out}/converted.exr", "converted_mean": float(converted.mean())}


def render_file(path: str, out: str) -> str:
    """Open ``path`` (the add-on not registered: a render farm) and render it."""
    bpy.ops.wm.open_mainfile(filepath=path)
    render(bpy.context.scene, out)
    return out


def _principled_with(kind: str) -> bpy.types.Material:
    """A material the converter must leave as it is, by ``kind``."""
    mat = bpy.data.materials.new(kind)
    if mat.node_tree is None:
        mat.use_nodes = True
    t = mat.node_tree
    p = next(n for n in t.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    img = bpy.data.images.new(f"{kind} image", 8, 8)
    img.colorspace_settings.name = "Non-Color"

    def tex(image=img):
        n = t.nodes.new("ShaderNodeTexImage")
        n.image = image
        return n
    if kind == "no principled":
        d = t.nodes.new("ShaderNodeBsdfDiffuse")
        t.links.new(d.outputs[0], next(n for n in t.nodes if n.bl_idname == "ShaderNodeOutputMaterial").inputs[0])
        t.nodes.remove(p)
    elif kind == "bump":
        b = t.nodes.new("ShaderNodeBump")
        t.links.new(tex().outputs["Color"], b.inputs["Height"])
        t.links.new(b.outputs["Normal"], p.inputs["Normal"])
    elif kind in ("object space", "missing image", "missing file", "linked strength"):
        nm = t.nodes.new("ShaderNodeNormalMap")
        if kind == "object space":
            nm.space = "OBJECT"
        if kind == "linked strength":
            v = t.nodes.new("ShaderNodeValue")
            t.links.new(v.outputs[0], nm.inputs["Strength"])
        if kind == "missing file":
            img.source, img.filepath = "FILE", "/nonexistent/normal.png"
        t.links.new(tex(None if kind == "missing image" else img).outputs["Color"], nm.inputs["Color"])
        t.links.new(nm.outputs["Normal"], p.inputs["Normal"])
    elif kind == "node group":
        g = bpy.data.node_groups.new("My normals", "ShaderNodeTree")
        g.interface.new_socket("Normal", in_out="OUTPUT", socket_type="NodeSocketVector")
        node = t.nodes.new("ShaderNodeGroup")
        node.node_tree = g
        t.links.new(node.outputs[0], p.inputs["Normal"])
    return mat


UNSUPPORTED = ("no principled", "bump", "object space", "missing image", "missing file", "linked strength", "node group",
               "no normal map")


def unsupported(out: str) -> dict:
    """One object per unsupported kind of material; Convert Materials on all of them."""
    perturbed_brdf.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    s = scene.perturbed_brdf
    s.output_dir = out
    lamp("SUN", name="Sun")
    before, names = {}, []
    for kind in UNSUPPORTED:
        bpy.ops.mesh.primitive_plane_add()
        ob = bpy.context.active_object
        ob.name = kind
        mat = _principled_with(kind)
        ob.data.materials.append(mat)
        before[kind] = snapshot(mat)
        names.append(ob.name)
    n_mats, n_imgs = len(bpy.data.materials), len(bpy.data.images)
    print("CONVERT", flush=True)
    r = bpy.ops.perturbed_brdf.convert_materials(object_names=",".join(names))
    print("DONE", flush=True)
    return {"r": list(r), "same": {k: snapshot(bpy.data.materials[k]) == before[k] for k in UNSUPPORTED},
            "slots": {k: bpy.data.objects[k].material_slots[0].material.name for k in UNSUPPORTED},
            "new_materials": len(bpy.data.materials) - n_mats, "new_images": len(bpy.data.images) - n_imgs}


def emission_and_alpha(out: str, backend: str) -> dict:
    """A plane whose Principled BSDF emits (0.2, 0.4, 0.6) at strength 2 with alpha 0.5, over a
    black world, under a sun of strength 0: converted, the render is the emission half let
    through: 0.5 x 2 x (0.2, 0.4, 0.6)."""
    perturbed_brdf.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    exact_cycles(scene, 16)
    bpy.ops.mesh.primitive_plane_add(size=4.0)
    ob = bpy.context.active_object
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.type, cam.data.ortho_scale, cam.location = "ORTHO", 2.0, (0.0, 0.0, 5.0)
    scene.collection.objects.link(cam)
    scene.camera = cam
    sun = lamp("SUN", energy=0.0, name="Sun")
    mat = _principled_with("no normal map")  # then given a normal map below
    t = mat.node_tree
    p = next(n for n in t.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    p.inputs["Emission Color"].default_value = (0.2, 0.4, 0.6, 1.0)
    p.inputs["Emission Strength"].default_value = 2.0
    p.inputs["Alpha"].default_value = 0.5
    nm = t.nodes.new("ShaderNodeNormalMap")
    tex = t.nodes.new("ShaderNodeTexImage")
    tex.image = _image("flat", np.full((8, 8), 0.5))
    tex.image.pixels.foreach_set(np.tile([0.5, 0.5, 1.0, 1.0], 64).astype(np.float32))
    t.links.new(tex.outputs["Color"], nm.inputs["Color"])
    t.links.new(nm.outputs["Normal"], p.inputs["Normal"])
    ob.data.materials.append(mat)
    s = scene.perturbed_brdf
    s.output_dir, s.backend, s.ambient, s.world_ambient = out, backend, 0.0, False
    r = bpy.ops.perturbed_brdf.convert_materials(object_names=ob.name, lights=sun.name)
    scene.cycles.shading_system = backend == "osl"
    scene.cycles.max_bounces = 8
    scene.cycles.transparent_max_bounces = 8
    px = render(scene, f"{out}/emission_{backend}.exr")
    rec = json.loads(ob.active_material[material.RECORD])
    return {"r": list(r), "mean": px.reshape(-1, 3).mean(0).tolist(), "spread": float(px.std(axis=(0, 1)).max()),
            "added": rec[convert.CONVERTED]["added"]}


def interpolations(out: str) -> dict:
    """A normal-mapped plane converted (exact, nodes) once per interpolation of its normal map's
    Image Texture node: what the twin's map nodes read with and what its record says."""
    perturbed_brdf.register()
    got = {}
    for interp in ("Linear", "Cubic", "Closest", "Smart"):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        scene = bpy.context.scene
        exact_cycles(scene, N)
        bpy.ops.mesh.primitive_plane_add(size=2.0)
        ob = bpy.context.active_object
        sun = lamp("SUN", energy=3.0, name="Sun")
        _toward(sun, (0.15, -0.1, 1.0))
        mat = bpy.data.materials.new("Wavy")
        if mat.node_tree is None:
            mat.use_nodes = True
        p = next(n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
        normal_mapped(mat.node_tree, p, 32)
        next(n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeTexImage").interpolation = interp
        ob.data.materials.append(mat)
        s = scene.perturbed_brdf
        s.output_dir, s.method, s.backend, s.world_ambient = f"{out}/{interp}", "exact", "nodes", False
        r = bpy.ops.perturbed_brdf.convert_materials(object_names=ob.name, lights="Sun")
        twin = ob.active_material
        rec = json.loads(twin[material.RECORD])
        got[interp] = {"r": list(r), "record": rec["interpolation"], "filtered": rec["filtered"],
                       "reason": rec["filtered_reason"], "neighbours": rec["neighbours"],
                       "reads": sorted({n.interpolation for n in twin.node_tree.nodes
                                        if n.bl_idname == "ShaderNodeTexImage" and n.label == "OffsetMap"})}
    return got
