"""EEVEE shadow checks for ``tests/test_eevee_shadows.py``: a box on a relief plane, lit by
one lamp of each type, rendered in EEVEE with the node material (classic, Blender's radiometry)
and with EEVEE's own Diffuse BSDF + Normal Map on the same map, shadows on and off.

The renders go to an ``.npz``; the test judges them (its masks and error measures are its own)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import bpy
import numpy as np
from mathutils import Vector

#: What the box scene's camera sees (ortho, from above): x and y from -HALF to HALF.
HALF = 2.0
#: The box: its centre and edge (it stands on the plane, z from 0 to EDGE).
BOX_CENTRE, EDGE = (0.2, 0.1, 0.4), 0.8
KD = 0.8
LAMP_AT = (1.8, -1.4, 1.6)


def relief_normals(size: int = 128, amplitude: float = 0.1, waves: int = 4) -> np.ndarray:
    """A tangent-space normal map (rows, cols, 3) encoded as (n + 1) / 2: an egg-crate
    h = a sin(2 pi w u) sin(2 pi w v), its slopes in UV units."""
    t = (np.arange(size) + 0.5) / size * 2 * math.pi * waves
    su, sv = np.sin(t), np.cos(t)
    dx = amplitude * np.outer(su, sv)  # dh/du on rows v, cols u (scaled; the map is the data)
    dy = amplitude * np.outer(sv, su)
    n = np.stack([-dx, -dy, np.ones_like(dx)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return (n + 1.0) / 2.0


def _scene(res: int, amplitude: float):
    from perturbed_brdf.blender import runtime
    from perturbed_brdf.harness import scene as sc
    scene = sc.reset()
    scene.render.engine = runtime.eevee_engine()
    ee = scene.eevee
    ee.taa_render_samples = 16
    for prop, on in (("use_shadows", True), ("use_raytracing", False), ("use_gtao", False)):
        if hasattr(ee, prop):
            setattr(ee, prop, on)
    scene.render.resolution_x = scene.render.resolution_y = res
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    scene.view_settings.view_transform = "Standard"
    s = scene.render.image_settings
    s.file_format, s.color_depth, s.color_mode = "OPEN_EXR", "32", "RGB"
    world = bpy.data.worlds.new("Black")
    world.color = (0.0, 0.0, 0.0)
    scene.world = world
    plane = sc.uv_plane(scene, "Relief", HALF, HALF)
    sc.ortho_camera(scene, location=(0, 0, 10), rotation_deg=(0, 0, 0), scale=2 * HALF)
    bpy.ops.mesh.primitive_cube_add(size=EDGE, location=BOX_CENTRE)
    box = bpy.context.active_object
    grey = bpy.data.materials.new("Box")
    if grey.node_tree is None:
        grey.use_nodes = True
    box.data.materials.append(grey)
    img = sc.float_image("Relief normals", relief_normals(amplitude=amplitude))
    return scene, plane, img


def _reference(img) -> bpy.types.Material:
    """EEVEE's own classic: Diffuse BSDF (KD) on Blender's Normal Map node, the map read Closest."""
    mat = bpy.data.materials.new("Diffuse BSDF + Normal Map")
    if mat.node_tree is None:
        mat.use_nodes = True
    t = mat.node_tree
    t.nodes.clear()
    tex = t.nodes.new("ShaderNodeTexImage")
    tex.image, tex.interpolation = img, "Closest"
    nm = t.nodes.new("ShaderNodeNormalMap")
    nm.space = "TANGENT"
    bsdf = t.nodes.new("ShaderNodeBsdfDiffuse")
    bsdf.inputs["Color"].default_value = (KD, KD, KD, 1.0)
    out = t.nodes.new("ShaderNodeOutputMaterial")
    t.links.new(tex.outputs["Color"], nm.inputs["Color"])
    t.links.new(nm.outputs["Normal"], bsdf.inputs["Normal"])
    t.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    return mat


def _ours(img, lamp) -> bpy.types.Material:
    from perturbed_brdf.blender import material, wiring
    sockets = material.settings_to_sockets("classic", Exponent=1.0, Ambient=0.0, DiffuseColor=(KD,) * 3,
                                           SpecularColor=(0.0,) * 3, radiometry="blender")
    mat, node = material.shader_material("Perturbed BRDF (nodes)", backend="nodes", normal_image=img,
                                         closest=True, sockets=sockets, normal_node=True)
    node[material.ROLE] = "lamp"
    mat[material.RECORD] = json.dumps({"backend": "nodes", "method": "classic"})
    wiring.wire_lights(mat, [lamp], scene=bpy.context.scene)
    return mat


def _lamp(scene, kind: str):
    data = bpy.data.lights.new(kind, kind.upper())
    if kind == "sun":
        data.energy, data.angle = 3.0, math.radians(2.0)
    else:
        data.energy, data.shadow_soft_size = 400.0, 0.1
    if kind == "spot":
        data.spot_size = math.radians(90.0)
    if kind == "area":
        data.size = 0.3
    ob = bpy.data.objects.new(kind, data)
    scene.collection.objects.link(ob)
    if kind == "sun":
        ob.rotation_euler = (math.radians(60.0), 0.0, math.radians(40.0))
    else:
        ob.location = LAMP_AT
        ob.rotation_euler = (-Vector(LAMP_AT)).to_track_quat("-Z", "Y").to_euler()
    return ob


def box_on_plane(out: str, kinds=("sun", "point", "spot", "area"), res: int = 96, amplitude: float = 0.1) -> dict:
    """Per lamp type: EEVEE's reference and ours, the lamp's shadow on and off; for the sun also
    ours with the EEVEE branch removed (the power check). Writes ``out``/box_on_plane.npz."""
    from perturbed_brdf.blender import eevee_shadow, wiring
    from perturbed_brdf.harness import scene as sc
    scene, plane, img = _scene(res, amplitude)
    renders, cases, lamps = {}, {}, []
    for kind in kinds:
        for ob in lamps:
            ob.hide_render = True
        lamp = _lamp(scene, kind)
        lamps.append(lamp)
        # new materials for each lamp: under software GL a frame after a lamp change that no
        # material follows waits for EEVEE's optimized shader (measured 9-14 s, else 1.5-2.5 s)
        ref, ours = _reference(img), _ours(img, lamp)
        cases[kind] = json.loads(ours[wiring.RECORD])["lighting"]["eevee"]
        for shadow in (True, False):  # EEVEE's shadows off: what compare --no-shadows renders
            scene.eevee.use_shadows = shadow
            for name, mat in (("ref", ref), ("ours", ours)):
                plane.data.materials.clear()
                plane.data.materials.append(mat)
                renders[f"{kind}/{name}/{'on' if shadow else 'off'}"] = sc.render(scene)
        scene.eevee.use_shadows = True
        if kind == "sun":
            eevee_shadow.strip(ours.node_tree)
            renders["sun/ours/stripped"] = sc.render(scene)
    np.savez(Path(out) / "box_on_plane.npz", **renders)
    return {"npz": str(Path(out) / "box_on_plane.npz"), "cases": cases, "res": res, "half": HALF,
            "box": {"centre": BOX_CENTRE, "edge": EDGE}}


def _on_off(scene, plane, mats: dict, prefix: str, renders: dict) -> None:
    from perturbed_brdf.harness import scene as sc
    for shadow in (True, False):
        scene.eevee.use_shadows = shadow
        for name, mat in mats.items():
            plane.data.materials.clear()
            plane.data.materials.append(mat)
            renders[f"{prefix}/{name}/{'on' if shadow else 'off'}"] = sc.render(scene)
    scene.eevee.use_shadows = True


def two_lamps(out: str, res: int = 96, amplitude: float = 0.1) -> dict:
    """A sun and a point lamp on the box scene: the point lamp's shadow falls inside the sun's
    light and the sun's inside the point lamp's. Ours wired to both (one shared visibility)
    against EEVEE's Diffuse BSDF; writes ``out``/two_lamps.npz (key ``two``)."""
    from perturbed_brdf.blender import material, wiring
    scene, plane, img = _scene(res, amplitude)
    sun, point = _lamp(scene, "sun"), _lamp(scene, "point")
    ours = _ours(img, sun)
    wiring.wire_lights(ours, [sun, point], scene=scene)
    renders = {}
    _on_off(scene, plane, {"ref": _reference(img), "ours": ours}, "two", renders)
    np.savez(Path(out) / "two_lamps.npz", **renders)
    return {"npz": str(Path(out) / "two_lamps.npz"), "case": json.loads(ours[material.RECORD])["lighting"]["eevee"]}


def point_radius(out: str, radii=(0.0, 0.1, 0.25, 0.5), distances=(1.0, 0.5), res: int = 96,
                 amplitude: float = 0.1) -> dict:
    """EEVEE's shadows off: ours against EEVEE's Diffuse BSDF under a point lamp of each radius
    at each height over the plane's centre (where the 1.1 % of issue 31 came from); writes
    ``out``/point_radius.npz (keys radius/height/ref, .../ours)."""
    from perturbed_brdf.harness import scene as sc
    scene, plane, img = _scene(res, amplitude)
    scene.eevee.use_shadows = False
    renders, lamp = {}, None
    for h in distances:
        for r in radii:
            if lamp is not None:
                lamp.hide_render = True
            lamp = _lamp(scene, "point")
            lamp.location, lamp.data.shadow_soft_size = (0.0, 0.0, h), r
            for name, mat in (("ref", _reference(img)), ("ours", _ours(img, lamp))):
                plane.data.materials.clear()
                plane.data.materials.append(mat)
                renders[f"{r:g}/{h:g}/{name}"] = sc.render(scene)
    np.savez(Path(out) / "point_radius.npz", **renders)
    return {"npz": str(Path(out) / "point_radius.npz")}


def cost(out: str, kind: str = "sun", frames: int = 3, res: int = 96) -> dict:
    """EEVEE frame times of ours with and without the shadow branch, EEVEE's shadows on: the
    first frame after the material is made (its shaders compiled) and the ones after it."""
    import time
    from perturbed_brdf.blender import eevee_shadow
    from perturbed_brdf.harness import scene as sc
    scene, plane, img = _scene(res, 0.1)
    lamp = _lamp(scene, kind)
    times = {}
    for name in ("branch", "stripped", "branch again", "stripped again"):
        mat = _ours(img, lamp)
        if name.startswith("stripped"):
            eevee_shadow.strip(mat.node_tree)
        plane.data.materials.clear()
        plane.data.materials.append(mat)
        t = []
        for _ in range(frames):
            t0 = time.perf_counter()
            sc.render(scene)
            t.append(time.perf_counter() - t0)
        times[name] = t
    return {"times_s": times, "engine": scene.render.engine, "res": res}
