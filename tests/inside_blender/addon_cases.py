"""Whole add-on cases the tests run inside Blender (``conftest.call_in_blender``): each builds
the bumps scene, drives the add-on's operators and returns what the test asserts on."""
import json
import math

import bpy

from perturbed_brdf.blender import node_group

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
    """Wire a sun and a point lamp (a spot is skipped) twice, then the point lamp alone."""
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
            else ["sun", "point"][pn.inputs["LightType"].default_value])
    vals = {"type": kind, "vec": list(pn.inputs["LightVector"].default_value),
            "strength": pn.inputs["Strength"].default_value, "ambient": pn.inputs["Ambient"].default_value}
    try:
        bpy.ops.perturbed_brdf.wire_lights(object_name=plane.name, lights="Spot")
        spot = ""
    except RuntimeError as e:
        spot = str(e)
    return {"r": [list(r1), list(r2), list(r3)], "first": first, "second": second, "third": third,
            "vals": vals, "spot": spot, "ambients": ambients, "kinds": kinds}
