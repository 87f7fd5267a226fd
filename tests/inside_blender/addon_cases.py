"""Whole add-on cases the tests run inside Blender (``conftest.call_in_blender``): each builds
the bumps scene, drives the add-on's operators and returns what the test asserts on."""
import json
import math

import bpy

from perturbed_brdf.blender import node_group
from perturbed_brdf.core import contract

from .addon_scene import bumps_scene, exact_cycles


def bake_material_sun_renders(out: str, backend: str) -> dict:
    """Bake, Create Material on ``backend``, wire a sun; render under two sun directions and save the .blend."""
    scene, plane, s = bumps_scene(out)
    exact_cycles(scene)
    r1 = bpy.ops.perturbed_brdf.bake_offset_map()
    s.backend = backend
    r2 = bpy.ops.perturbed_brdf.create_material(object_name=plane.name)
    if backend == "osl":
        assert scene.render.engine == "CYCLES" and scene.cycles.shading_system
    else:  # the node group renders with SVM
        scene.render.engine = "CYCLES"
        scene.cycles.shading_system = False
    bpy.ops.object.light_add(type="SUN", rotation=(math.radians(25), math.radians(10), 0))
    sun = bpy.context.active_object
    sun.data.energy = 1.5
    r3 = bpy.ops.perturbed_brdf.wire_lights(object_name=plane.name)
    r3b = bpy.ops.perturbed_brdf.wire_lights(object_name=plane.name)  # idempotent

    def sun_dir():
        bpy.context.view_layer.update()
        m = sun.matrix_world
        return [m[0][2], m[1][2], m[2][2]]
    renders = []
    for i, rot in enumerate([(25, 10, 0), (-30, 20, 0)]):
        sun.rotation_euler = tuple(math.radians(a) for a in rot)
        d = sun_dir()
        scene.render.filepath = f"{out}/render{i}.exr"
        bpy.ops.render.render(write_still=True)
        renders.append({"path": scene.render.filepath, "light": d})
    mat = plane.active_material
    tree = mat.node_tree
    scripts = [n for n in tree.nodes if n.bl_idname in ("ShaderNodeScript", "ShaderNodeGroup")]
    bpy.ops.wm.save_as_mainfile(filepath=f"{out}/scene.blend")
    return {"ops": [list(r) for r in (r1, r2, r3, r3b)], "renders": renders,
            "map": bpy.path.abspath(s.map_image.filepath), "packed": bool(s.map_image.packed_file),
            "scripts": len(scripts), "record": json.loads(mat["perturbed_brdf"]),
            "drivers": len(tree.animation_data.drivers), "energy": sun.data.energy,
            "kd": list(s.diffuse_color), "ks": list(s.specular_color), "ambient": s.ambient}


def wire_lights_twice_then_one(out: str, backend: str) -> dict:
    """Wire a sun, a point and a spot lamp twice, then the point lamp alone, then the spot."""
    scene, plane, s = bumps_scene(out)
    exact_cycles(scene)
    bpy.ops.perturbed_brdf.bake_offset_map()
    s.backend = backend
    bpy.ops.perturbed_brdf.create_material(object_name=plane.name)
    bpy.ops.object.light_add(type="SUN")
    bpy.ops.object.light_add(type="POINT", location=(0.5, -0.3, 1.2))
    point = bpy.context.active_object
    point.data.energy = 40.0
    bpy.ops.object.light_add(type="SPOT")
    tree = plane.active_material.node_tree

    def count():
        return (sum(n.bl_idname in ("ShaderNodeScript", "ShaderNodeGroup") for n in tree.nodes),
                sum(n.bl_idname == "ShaderNodeAddShader" for n in tree.nodes),
                len(tree.animation_data.drivers) if tree.animation_data else 0)
    bpy.context.view_layer.objects.active = plane
    for o in bpy.context.selected_objects:
        o.select_set(False)
    r1 = bpy.ops.perturbed_brdf.wire_lights(object_name=plane.name)
    first = count()
    lamp_nodes = [n for n in tree.nodes if n.bl_idname in ("ShaderNodeScript", "ShaderNodeGroup")]
    ambients = sorted(n.inputs["Ambient"].default_value for n in lamp_nodes)
    kinds = sorted(n.bl_idname for n in lamp_nodes)
    del lamp_nodes  # the next wiring removes nodes: no Python reference may outlive them
    r2 = bpy.ops.perturbed_brdf.wire_lights(object_name=plane.name)
    second = count()
    r3 = bpy.ops.perturbed_brdf.wire_lights(object_name=plane.name, lights=point.name)
    third = count()
    scripts = [n for n in tree.nodes if n.bl_idname in ("ShaderNodeScript", "ShaderNodeGroup")]
    bpy.context.view_layer.update()
    pn = scripts[0]
    kind = (node_group.spec_of(pn.node_tree).light_type if pn.bl_idname == "ShaderNodeGroup"
            else contract.LIGHT_TYPES[pn.inputs["LightType"].default_value])
    vals = {"type": kind, "vec": list(pn.inputs["LightVector"].default_value),
            "strength": pn.inputs["Strength"].default_value, "ambient": pn.inputs["Ambient"].default_value}
    del scripts, pn
    rs = bpy.ops.perturbed_brdf.wire_lights(object_name=plane.name, lights="Spot")
    sn = next(n for n in tree.nodes if n.get("perturbed_brdf_role") == "lamp")
    spot = [list(rs), node_group.spec_of(sn.node_tree).light_type if sn.bl_idname == "ShaderNodeGroup"
            else contract.LIGHT_TYPES[sn.inputs["LightType"].default_value], count()]
    return {"r": [list(r1), list(r2), list(r3)], "first": first, "second": second, "third": third,
            "vals": vals, "spot": spot, "ambients": ambients, "kinds": kinds}


def _render(scene, path: str):
    import numpy as np
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(path)
    px = np.array(img.pixels[:], np.float64).reshape(img.size[1], img.size[0], 4)[..., :3]
    bpy.data.images.remove(img)
    return px


def _use_engine(scene, backend: str) -> None:
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.shading_system = backend == "osl"


def rebuild_keeps_the_lamps(out: str, backend: str) -> dict:
    """Wire a sun and a point lamp, then Create Material again: the lamps stay wired (and a
    deleted one is named)."""
    scene, plane, s = bumps_scene(out)
    exact_cycles(scene)
    bpy.ops.perturbed_brdf.bake_offset_map()
    s.backend = backend
    bpy.ops.perturbed_brdf.create_material(object_name=plane.name)
    _use_engine(scene, backend)
    bpy.ops.object.light_add(type="SUN", rotation=(math.radians(20), 0, 0))
    bpy.ops.object.light_add(type="POINT", location=(0.4, 0.2, 1.5))
    bpy.context.active_object.data.energy = 30.0
    bpy.ops.perturbed_brdf.wire_lights(object_name=plane.name, lights="Point,Sun")  # point first
    types = sorted((n["perturbed_brdf_lamp"], node_group.spec_of(n.node_tree).light_type
                    if n.bl_idname == "ShaderNodeGroup" else contract.LIGHT_TYPES[n.inputs["LightType"].default_value])
                   for n in plane.active_material.node_tree.nodes if n.get("perturbed_brdf_role") == "lamp")
    before = float(_render(scene, f"{out}/before.exr").mean())
    r = bpy.ops.perturbed_brdf.create_material(object_name=plane.name)
    _use_engine(scene, backend)
    after = float(_render(scene, f"{out}/after.exr").mean())
    rec = json.loads(plane.active_material["perturbed_brdf"])
    lamp_nodes = sum(n.get("perturbed_brdf_role") == "lamp" for n in plane.active_material.node_tree.nodes)
    bpy.data.objects.remove(bpy.data.objects["Point"])
    r2 = bpy.ops.perturbed_brdf.create_material(object_name=plane.name)
    rec2 = json.loads(plane.active_material["perturbed_brdf"])
    return {"r": [list(r), list(r2)], "before": before, "after": after, "lamps": rec["lamps"], "types": types,
            "lamp_nodes": lamp_nodes, "lamps_after_delete": rec2["lamps"]}


def two_uv_maps_and_a_rename(out: str) -> dict:
    """A plane whose second UV map (the active one) is rotated, the first one rendering: classic
    on OSL, on nodes and through Blender's own Normal Map node; then the render map renamed."""
    import numpy as np
    from perturbed_brdf.blender import material, wiring
    scene, plane, s = bumps_scene(out)
    exact_cycles(scene)
    bpy.ops.perturbed_brdf.bake_offset_map()
    me = plane.data
    rot = me.uv_layers.new(name="Rotated")
    for d in rot.data:
        u, v = d.uv
        d.uv = (1.0 - v, u)  # 90 degrees: its tangent is the first map's bitangent
    me.uv_layers.active = rot  # what the UV editor shows ...
    me.uv_layers["UVMap"].active_render = True  # ... and what Blender renders with
    bpy.ops.object.light_add(type="SUN", rotation=(math.radians(35), math.radians(-20), 0))
    sun = bpy.context.active_object
    s.method = "classic"
    got = {}
    for backend in ("osl", "nodes"):
        s.backend = backend
        bpy.ops.perturbed_brdf.create_material(object_name=plane.name)
        bpy.ops.perturbed_brdf.wire_lights(object_name=plane.name, lights=sun.name)
        _use_engine(scene, backend)
        got[backend] = _render(scene, f"{out}/{backend}.exr")
        if backend == "nodes":
            me.uv_layers["UVMap"].name = "Main"  # renaming the render map changes nothing
            got["renamed"] = _render(scene, f"{out}/renamed.exr")
            me.uv_layers["Main"].name = "UVMap"
    # the independent reference: Blender's Normal Map node (render UV map) -> the same lighting
    v = json.loads(plane.active_material["perturbed_brdf"])
    sockets = material.settings_to_sockets("classic", Exponent=float(s.exponent), Ambient=float(s.ambient),
                                           DiffuseColor=tuple(s.diffuse_color),
                                           SpecularColor=tuple(s.specular_color))
    ref, node = material.shader_material("reference", backend="nodes", normal_image=s.normal_image,
                                         sockets=sockets, normal_node=True)
    node["perturbed_brdf_role"] = "lamp"
    ref["perturbed_brdf"] = json.dumps(v)
    wiring.wire_lights(ref, [sun])
    plane.material_slots[0].material = ref
    _use_engine(scene, "nodes")
    got["reference"] = _render(scene, f"{out}/reference.exr")

    def rmse(a, b):
        return float(np.sqrt(np.mean((got[a] - got[b]) ** 2)))
    return {"osl_vs_reference": rmse("osl", "reference"), "nodes_vs_reference": rmse("nodes", "reference"),
            "renamed_vs_nodes": float(np.abs(got["renamed"] - got["nodes"]).max()),
            "mean": float(got["reference"].mean()), "uv_map": v.get("uv_map")}


def srgb_datablock_bakes_as_its_file(out: str, height_png: str) -> dict:
    """A 16-bit PNG height map loaded as an image datablock in sRGB (Blender's default for PNG,
    which linearizes a float buffer), baked from the datablock, packed, and from the file."""
    from perturbed_brdf.core import imageio
    scene, plane, s = bumps_scene(out)
    img = bpy.data.images.load(height_png)
    img.colorspace_settings.name = "sRGB"
    maps = {}
    for kind in ("file", "image", "packed"):
        s.output_dir = f"{out}/{kind}"
        if kind == "file":
            s.source_kind, s.filepath = "FILE", height_png
        else:
            s.source_kind, s.image = "IMAGE", img
            if kind == "packed":
                img.pack()
        r = bpy.ops.perturbed_brdf.bake_offset_map()
        assert r == {"FINISHED"}, (kind, r)
        path = bpy.path.abspath(s.map_image.filepath) if s.map_image.filepath else ""
        maps[kind] = imageio.read_image(path)[0] if path else None
    return {"colorspace": img.colorspace_settings.name, "is_float": img.is_float,
            "image_vs_file": float(abs(maps["image"] - maps["file"]).max()),
            "packed_vs_file": float(abs(maps["packed"] - maps["file"]).max())}


def create_material_keeps_the_replaced_material(out: str) -> dict:
    """An artist's textured material on the plane; Create Material twice (a rebuild); save,
    reopen: the artist's material is in the file, untouched, and named by ours."""
    scene, plane, s = bumps_scene(out)
    artist = bpy.data.materials.new("Artist")
    if artist.node_tree is None:
        artist.use_nodes = True
    bsdf = next(n for n in artist.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    bsdf.inputs["Roughness"].default_value = 0.321
    tex = artist.node_tree.nodes.new("ShaderNodeTexChecker")
    artist.node_tree.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    plane.data.materials.append(artist)
    before = artist.users
    bpy.ops.perturbed_brdf.bake_offset_map()
    r1 = bpy.ops.perturbed_brdf.create_material(object_name=plane.name)
    first = plane.active_material.name
    r2 = bpy.ops.perturbed_brdf.create_material(object_name=plane.name)  # a rebuild
    ours = [m.name for m in bpy.data.materials if "perturbed_brdf" in m]
    path = f"{out}/kept.blend"
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    found = bpy.data.materials.get("Artist")
    plane = bpy.data.objects["Plane"]
    tree = found.node_tree if found is not None else None
    bsdf = next((n for n in tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled"), None) if tree else None
    original = plane.active_material.get("perturbed_brdf_original")
    slot = plane.active_material.name
    # Use Original / Use Perturbed on Create Material's build, with another object sharing the original
    bpy.ops.mesh.primitive_cube_add(location=(3.0, 0.0, 0.0))
    cube = bpy.context.active_object
    cube.data.materials.append(bpy.data.materials["Artist"])
    for o in bpy.context.scene.objects:
        o.select_set(False)
    back = [list(bpy.ops.perturbed_brdf.use_material(which="original")), plane.active_material.name]
    again = [list(bpy.ops.perturbed_brdf.use_material(which="perturbed")), plane.active_material.name,
             cube.active_material.name]
    return {"r": [list(r1), list(r2)], "users_before": before, "first": first, "ours": ours,
            "back": back, "again": again,
            "found": found is not None,
            "roughness": bsdf.inputs["Roughness"].default_value if bsdf else None,
            "base_linked": bool(bsdf and bsdf.inputs["Base Color"].is_linked
                                and bsdf.inputs["Base Color"].links[0].from_node.bl_idname == "ShaderNodeTexChecker"),
            "original": original.name if original is not None else None,
            "slot": slot}


def bake_from_a_normal_map(out: str) -> dict:
    """Bake from a normal-map datablock (Non-Color, with 5 zero texels), then classic; the same
    from an sRGB datablock and with the DirectX convention (both need a normal map written)."""
    import numpy as np
    from perturbed_brdf.harness import scene as sc
    scene, plane, s = bumps_scene(out)
    n = np.zeros((32, 48, 3), np.float32)
    y, x = (np.mgrid[0:32, 0:48] + 0.5) / 32
    n[..., 0], n[..., 1] = 0.3 * np.sin(6 * x), 0.2 * np.cos(5 * y)
    n[..., 2] = np.sqrt(1 - n[..., 0] ** 2 - n[..., 1] ** 2)
    rgb = (n + 1) / 2
    rgb[0, :5] = 0.5  # five texels that are no normal
    got = {}
    for case, colour, convention in (("data", "Non-Color", "opengl"), ("srgb", "sRGB", "opengl"),
                                     ("directx", "Non-Color", "directx")):
        img = sc.float_image(f"normals_{case}", rgb)
        img.colorspace_settings.name = colour
        s.source_kind, s.image, s.source, s.convention = "IMAGE", img, "normal", convention
        s.normal_image = None
        s.output_dir = f"{out}/{case}"
        print(f"CASE {case}", flush=True)  # the operators' reports follow on stdout
        r = bpy.ops.perturbed_brdf.bake_offset_map()
        s.method = "classic"
        r2 = bpy.ops.perturbed_brdf.create_material(object_name=plane.name)
        got[case] = {"r": [list(r), list(r2)], "normal_image": s.normal_image.name if s.normal_image else None,
                     "source": img.name}
    return got


def handler_reads_only_what_changed(out: str) -> dict:
    """A 300-object scene with three wired materials: how often each step makes the lamp handler
    read drivers (the slow check), and what the records say after the steps that re-wire."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
    import bench_lamp_handler
    from perturbed_brdf.blender import wiring
    objs, sun, point = bench_lamp_handler.build(300, 3, out)
    reads = {"n": 0}
    original = wiring.wired_lamps

    def counted(mat):
        reads["n"] += 1
        return original(mat)
    wiring.wired_lamps = counted
    vl = bpy.context.view_layer
    mat = objs[0].active_material
    got = {}
    for name, step in (("settle", lambda: None),
                       ("drag a mesh", lambda: setattr(objs[100], "location", (4.0, 5.0, 0.5))),
                       ("drag a lamp", lambda: setattr(sun, "rotation_euler", (0.6, 0.1, 0.0))),
                       ("lamp power", lambda: setattr(point.data, "energy", 55.0)),
                       ("material edit", lambda: setattr(mat, "diffuse_color", (0.2, 0.3, 0.4, 1.0))),
                       ("lamp type", lambda: setattr(point.data, "type", "SPOT")),
                       ("rename", lambda: setattr(point, "name", "Renamed")),
                       ("delete", lambda: bpy.data.objects.remove(sun))):
        reads["n"] = 0
        step()
        vl.update()
        got[name] = {"reads": reads["n"], "lamps": json.loads(mat["perturbed_brdf"])["lamps"],
                     "types": [s[1] for s in json.loads(mat["perturbed_brdf"])["lighting"]["state"]]}
    wiring.wired_lamps = original
    return got


def words() -> dict:
    """Every registered setting and operator of the add-on, as the panel and tooltips show them:
    (identifier, label, description) of each property and enum item, each operator's tooltip
    (its dynamic one for every case it has), and the panel's defaults."""
    import perturbed_brdf
    from types import SimpleNamespace
    from perturbed_brdf.blender import addon
    perturbed_brdf.register()

    def props(rna):
        out = []
        for p in rna.properties:
            if p.identifier == "rna_type":
                continue
            items = [[i.identifier, i.name, i.description] for i in getattr(p, "enum_items", [])]
            out.append({"id": p.identifier, "label": p.name, "description": p.description, "items": items})
        return out
    s = bpy.context.scene.perturbed_brdf
    ops = {}
    for cls in addon.CLASSES:
        if not issubclass(cls, bpy.types.Operator):
            continue
        rna = getattr(bpy.ops, cls.bl_idname.split(".")[0]).__getattr__(cls.bl_idname.split(".")[1]).get_rna_type()
        tips = [rna.description]
        if cls.bl_idname == "perturbed_brdf.use_material":
            tips += [cls.description(bpy.context, SimpleNamespace(which=w)) for w in ("original", "perturbed")]
        ops[cls.bl_idname] = {"label": cls.bl_label, "tips": tips, "props": props(rna)}
    s.backend = "nodes"
    nodes_tip = bpy.types.PERTURBED_BRDF_OT_create_material.description(bpy.context, None)
    s.backend = "osl"
    osl_tip = bpy.types.PERTURBED_BRDF_OT_create_material.description(bpy.context, None)
    return {"settings": props(type(s).bl_rna), "operators": ops, "create_tips": [osl_tip, nodes_tip],
            "defaults": {"layout": s.layout, "strength": s.strength, "budget_levels": round(s.budget_levels, 9)}}


def wire_lights_by_selection(out: str) -> dict:
    """Wire Lights with no names given, as an artist selects: the lamps selected and the mesh
    active, the mesh selected and a lamp active, several meshes (one without our material), and
    nothing that fits. Returns each case's result and the lamps each material was wired to."""
    scene, plane, s = bumps_scene(out)
    bpy.ops.perturbed_brdf.bake_offset_map()
    s.backend = "nodes"
    bpy.ops.perturbed_brdf.create_material(object_name=plane.name)
    bpy.ops.mesh.primitive_plane_add(size=1.0, location=(3.0, 0.0, 0.0))
    other = bpy.context.active_object
    bpy.ops.perturbed_brdf.create_material(object_name=other.name)
    bpy.ops.mesh.primitive_cube_add(location=(-3.0, 0.0, 0.0))
    plain = bpy.context.active_object
    bpy.ops.object.light_add(type="SUN")
    sun = bpy.context.active_object
    bpy.ops.object.light_add(type="POINT", location=(0.5, -0.3, 1.2))
    point = bpy.context.active_object
    vl = bpy.context.view_layer

    def lamps(ob):
        return json.loads(ob.active_material["perturbed_brdf"]).get("lamps") or []

    def run(selected, active):
        for o in scene.objects:
            o.select_set(o in selected)
        vl.objects.active = active
        try:
            res = list(bpy.ops.perturbed_brdf.wire_lights())
        except RuntimeError as e:
            res = str(e)
        return {"result": res, "plane": lamps(plane), "other": lamps(other)}
    return {"lamps then mesh": run([point, plane], plane),
            "mesh then lamp": run([plane, sun], sun),
            "several meshes": run([plane, other, plain, point], point),
            "only a lamp": run([sun], sun),
            "a mesh without ours": run([plain, sun], plain),
            "plain untouched": "perturbed_brdf" not in (plain.active_material or {})}


def bake_and_convert_in_an_unsaved_file(out: str) -> dict:
    """A new, unsaved file: Bake and Convert with the default output folder (//) pack their maps
    into the file; saved, reopened and unpacked, the maps come out beside the .blend. With Pack
    Maps off, the bake says how to choose a folder."""
    import os
    scene, plane, s = bumps_scene(out)
    s.output_dir = "//"
    assert not bpy.data.filepath
    r_bake = list(bpy.ops.perturbed_brdf.bake_offset_map())
    m = s.map_image
    baked = {"packed": m.packed_file is not None, "filepath": m.filepath_raw,
             "on_disk": os.path.exists(bpy.path.abspath(m.filepath_raw)) if bpy.data.filepath else None}
    r_mat = list(bpy.ops.perturbed_brdf.create_material(object_name=plane.name))
    # a textured Principled + Normal Map material, converted in the same unsaved file
    mat = bpy.data.materials.new("Tex")
    if mat.node_tree is None:
        mat.use_nodes = True
    from inside_blender.convert_cases import normal_mapped
    normal_mapped(mat.node_tree, next(x for x in mat.node_tree.nodes if x.bl_idname == "ShaderNodeBsdfPrincipled"), 32)
    bpy.ops.mesh.primitive_plane_add(size=1.0, location=(3.0, 0.0, 0.0))
    other = bpy.context.active_object
    other.data.materials.append(mat)
    r_conv = list(bpy.ops.perturbed_brdf.convert_materials(object_names=other.name))
    twin_maps = [i.name for i in bpy.data.images if i.get("perturbed_brdf_layout") and i != m]
    packed = all(bpy.data.images[n].packed_file is not None for n in twin_maps)
    path = os.path.join(out, "saved", "first.blend")
    os.makedirs(os.path.dirname(path))
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    bpy.ops.file.unpack_all(method="WRITE_ORIGINAL")  # where the maps say they belong
    written = sorted(os.listdir(os.path.dirname(path)))
    s = bpy.context.scene.perturbed_brdf
    s.pack_map = False
    bpy.ops.wm.read_homefile(use_empty=True)
    scene, plane, s = bumps_scene(out)
    s.output_dir, s.pack_map = "//", False
    try:
        refused = list(bpy.ops.perturbed_brdf.bake_offset_map())
    except RuntimeError as e:
        refused = str(e)
    from perturbed_brdf.blender import baking
    return {"bake": r_bake, "material": r_mat, "convert": r_conv, "baked": baked, "twin_maps": twin_maps,
            "twins_packed": packed, "written": written, "refused": refused,
            "unsaved_folders": sorted(str(f) for f in baking._UNSAVED)}


def frozen_drivers_render_the_same(out: str) -> dict:
    """A wired material rendered, its drivers frozen (``wiring.freeze_drivers``, what a counted
    render does), rendered again; then the sun turned and rendered once more."""
    from perturbed_brdf.blender import wiring
    scene, plane, s = bumps_scene(out)
    exact_cycles(scene)
    bpy.ops.perturbed_brdf.bake_offset_map()
    s.backend = "osl"
    bpy.ops.perturbed_brdf.create_material(object_name=plane.name)
    bpy.ops.object.light_add(type="SUN", rotation=(math.radians(25), math.radians(10), 0))
    sun = bpy.context.active_object
    bpy.ops.perturbed_brdf.wire_lights(object_name=plane.name)
    mat = plane.active_material
    paths = []

    def render(name):
        scene.render.filepath = f"{out}/{name}.exr"
        bpy.ops.render.render(write_still=True)
        paths.append(scene.render.filepath)
    render("driven")
    before = len(mat.node_tree.animation_data.drivers)
    frozen = wiring.freeze_drivers([mat, None])
    render("frozen")
    sun.rotation_euler = (math.radians(-30), math.radians(20), 0)
    render("turned")
    return {"paths": paths, "drivers_before": before, "frozen": frozen,
            "drivers_after": len(mat.node_tree.animation_data.drivers)}
