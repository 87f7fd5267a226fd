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


def _scene(res: int, amplitude: float, samples: int = 16):
    from perturbed_brdf.blender import runtime
    from perturbed_brdf.harness import scene as sc
    scene = sc.reset()
    scene.render.engine = runtime.eevee_engine()
    ee = scene.eevee
    ee.taa_render_samples = samples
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


def _reference(img, principled: bool = False) -> bpy.types.Material:
    """EEVEE's own classic: Diffuse BSDF (KD) on Blender's Normal Map node, the map read Closest;
    ``principled``: a Principled BSDF there, base colour KD, no specular (IOR level 0)."""
    mat = bpy.data.materials.new("Principled + Normal Map" if principled else "Diffuse BSDF + Normal Map")
    if mat.node_tree is None:
        mat.use_nodes = True
    t = mat.node_tree
    t.nodes.clear()
    tex = t.nodes.new("ShaderNodeTexImage")
    tex.image, tex.interpolation = img, "Closest"
    nm = t.nodes.new("ShaderNodeNormalMap")
    nm.space = "TANGENT"
    bsdf = t.nodes.new("ShaderNodeBsdfPrincipled" if principled else "ShaderNodeBsdfDiffuse")
    bsdf.inputs["Base Color" if principled else "Color"].default_value = (KD, KD, KD, 1.0)
    if principled:
        bsdf.inputs["Specular IOR Level"].default_value = 0.0
        bsdf.inputs["Roughness"].default_value = 1.0
    out = t.nodes.new("ShaderNodeOutputMaterial")
    t.links.new(tex.outputs["Color"], nm.inputs["Color"])
    t.links.new(nm.outputs["Normal"], bsdf.inputs["Normal"])
    t.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    return mat


def _ours(img, lamp, ks: float = 0.0, exponent: float = 1.0) -> bpy.types.Material:
    from perturbed_brdf.blender import material, wiring
    sockets = material.settings_to_sockets("classic", Exponent=exponent, Ambient=0.0, DiffuseColor=(KD,) * 3,
                                           SpecularColor=(ks,) * 3, radiometry="blender")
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


def box_on_plane(out: str, kinds=("sun", "point", "spot", "area"), res: int = 96, amplitude: float = 0.1,
                 principled: bool = False, samples: int = 16) -> dict:
    """Per lamp type: EEVEE's reference and ours, the lamp's shadow on and off; for the sun also
    both with the box's Cast Shadow off ('sun/ref|ours/uncast'), and ours with the EEVEE branch
    removed (the power check); with ``principled`` also Principled +
    Normal Map, shadows on (key 'kind/principled/on'), at ``samples`` anti-aliasing samples.
    Writes ``out``/box_on_plane.npz."""
    from perturbed_brdf.blender import eevee_shadow, wiring
    from perturbed_brdf.harness import scene as sc
    scene, plane, img = _scene(res, amplitude, samples)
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
        if principled:
            plane.data.materials.clear()
            plane.data.materials.append(_reference(img, principled=True))
            renders[f"{kind}/principled/on"] = sc.render(scene)
            plane.data.materials.clear()
            plane.data.materials.append(ours)
        if kind == "sun":  # the box's own Cast Shadow off: EEVEE drops its shadow, ours with it
            box = bpy.data.objects["Cube"]
            box.visible_shadow = False
            for name, mat in (("ref", _reference(img)), ("ours", _ours(img, lamp))):
                plane.data.materials.clear()
                plane.data.materials.append(mat)
                renders[f"sun/{name}/uncast"] = sc.render(scene)
            box.visible_shadow = True
            plane.data.materials.clear()
            plane.data.materials.append(ours)
            emission_surface(ours)
            renders["sun/ours/stripped"] = sc.render(scene)
    np.savez(Path(out) / "box_on_plane.npz", **renders)
    return {"npz": str(Path(out) / "box_on_plane.npz"), "cases": cases, "res": res, "half": HALF,
            "box": {"centre": BOX_CENTRE, "edge": EDGE}}


def emission_surface(mat) -> None:
    """The material as before the engines shadowed it: its output fed by its lamp node's
    emission, no EEVEE branch, no Cycles surface (the power checks' material)."""
    from perturbed_brdf.blender import eevee_shadow, shadowed_surface, wiring
    tree = mat.node_tree
    lamp = wiring.managed(tree, "lamp")[0]
    tree.links.new(lamp.outputs["Emission"], wiring.surface_input(tree, wiring.material_output(tree)))
    shadowed_surface.strip_cycles(tree)
    eevee_shadow.strip(tree)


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
    """A sun and a point lamp on the box scene, from opposite sides: the point lamp's shadow
    falls inside the sun's light and the sun's inside the point lamp's. Ours wired to both (one shared visibility)
    against EEVEE's Diffuse BSDF; writes ``out``/two_lamps.npz (key ``two``)."""
    from perturbed_brdf.blender import material, wiring
    from perturbed_brdf.harness import scene as sc
    scene, plane, img = _scene(res, amplitude)
    sun, point = _lamp(scene, "sun"), _lamp(scene, "point")
    point.location = (-LAMP_AT[0], -LAMP_AT[1], LAMP_AT[2])  # the other side: the shadows fall apart
    ours = _ours(img, sun)
    wiring.wire_lights(ours, [sun, point], scene=scene)
    renders = {}
    _on_off(scene, plane, {"ref": _reference(img), "ours": ours}, "two", renders)
    # with a specular lobe (ks 0.5, n 50): against the sum of one-lamp renders, each exact
    spec = {}
    for name, lamps in (("both", [sun, point]), ("sun", [sun]), ("point", [point])):
        spec[name] = _ours(img, sun, ks=0.5, exponent=50.0)
        wiring.wire_lights(spec[name], lamps, scene=scene)
    for name, mat in spec.items():  # a one-lamp render with only that lamp in the scene
        sun.hide_render, point.hide_render = name == "point", name == "sun"
        plane.data.materials.clear()
        plane.data.materials.append(mat)
        renders[f"spec/{name}"] = sc.render(scene)
    sun.hide_render = point.hide_render = False
    np.savez(Path(out) / "two_lamps.npz", **renders)
    return {"npz": str(Path(out) / "two_lamps.npz"), "case": json.loads(ours[material.RECORD])["lighting"]["eevee"]}


#: (EEVEE's light threshold, the point lamp's radius, its soft falloff): Blender's defaults first
POINT_SETTINGS = ((0.01, 0.1, True), (1e-5, 0.1, True), (1e-5, 0.0, True), (1e-5, 0.1, False), (0.01, 0.0, False))


def point_lamp(out: str, res: int = 96, amplitude: float = 0.1) -> dict:
    """EEVEE's shadows off, the point lamp of the box scene: EEVEE's Diffuse BSDF, ours with its
    EEVEE branch and ours without it, for each of ``POINT_SETTINGS`` (where the 1.1 % of issue
    31 came from); writes ``out``/point_lamp.npz (keys 'threshold/radius/soft/which')."""
    from perturbed_brdf.blender import eevee_shadow
    from perturbed_brdf.harness import scene as sc
    scene, plane, img = _scene(res, amplitude)
    scene.eevee.use_shadows = False
    lamp, renders = _lamp(scene, "point"), {}
    for thr, radius, soft in POINT_SETTINGS:
        scene.eevee.light_threshold, lamp.data.shadow_soft_size = thr, radius
        if hasattr(lamp.data, "use_soft_falloff"):
            lamp.data.use_soft_falloff = soft
        ours, bare = _ours(img, lamp), _ours(img, lamp)
        eevee_shadow.strip(bare.node_tree)
        for name, mat in (("ref", _reference(img)), ("branch", ours), ("no branch", bare)):
            plane.data.materials.clear()
            plane.data.materials.append(mat)
            renders[f"{thr:g}/{radius:g}/{soft}/{name}"] = sc.render(scene)
    np.savez(Path(out) / "point_lamp.npz", **renders)
    return {"npz": str(Path(out) / "point_lamp.npz")}


def cost(out: str, kind: str = "sun", rounds: int = 3, res: int = 96) -> dict:
    """EEVEE frame times of ours with and without the shadow branch, EEVEE's shadows on,
    interleaved: each round makes each material afresh and renders it twice, the first frame
    (its shaders compiled) and the next."""
    import time
    from perturbed_brdf.blender import eevee_shadow
    from perturbed_brdf.harness import scene as sc
    scene, plane, img = _scene(res, 0.1)
    lamp = _lamp(scene, kind)
    times = {"branch": [], "no branch": []}
    for _ in range(rounds):
        for name, t in times.items():
            mat = _ours(img, lamp)
            if name == "no branch":
                eevee_shadow.strip(mat.node_tree)
            plane.data.materials.clear()
            plane.data.materials.append(mat)
            pair = []
            for _frame in range(2):
                t0 = time.perf_counter()
                sc.render(scene)
                pair.append(time.perf_counter() - t0)
            t.append(pair)
    return {"times_s": times, "engine": scene.render.engine, "res": res}


def _sky(world) -> None:
    """A world that is not a plain colour: a vertical gradient, dark below, bright above."""
    t = world.node_tree
    t.nodes.clear()
    coord, sep = t.nodes.new("ShaderNodeTexCoord"), t.nodes.new("ShaderNodeSeparateXYZ")
    ramp, bg, out = t.nodes.new("ShaderNodeMapRange"), t.nodes.new("ShaderNodeBackground"), \
        t.nodes.new("ShaderNodeOutputWorld")
    ramp.inputs["From Min"].default_value, ramp.inputs["To Min"].default_value = -1.0, 0.0
    ramp.inputs["To Max"].default_value = 0.3
    t.links.new(coord.outputs["Generated"], sep.inputs[0])
    t.links.new(sep.outputs["Z"], ramp.inputs["Value"])
    t.links.new(ramp.outputs["Result"], bg.inputs["Strength"])
    t.links.new(bg.outputs["Background"], out.inputs["Surface"])


def worlds(out: str, res: int = 96) -> dict:
    """Where the shared visibility leans on the world: ours with its EEVEE branch against ours
    without it, EEVEE's shadows off (the branch's visibility should be 1 everywhere), under a
    plain grey world, the same with EEVEE's ambient occlusion, and a gradient sky; and the branch
    with shadows on (its visibility in the box's shadow). Writes ``out``/worlds.npz (keys
    'world/branch', 'world/no branch', 'world/branch on')."""
    from perturbed_brdf.blender import eevee_shadow
    from perturbed_brdf.harness import scene as sc
    scene, plane, img = _scene(res, 0.1)
    lamp = _lamp(scene, "sun")
    renders = {}
    for name in ("plain", "plain + AO", "sky"):
        w = bpy.data.worlds.new(name)
        if w.node_tree is None:
            w.use_nodes = True
        if name == "sky":
            _sky(w)
        else:
            w.node_tree.nodes["Background"].inputs["Color"].default_value = (0.2, 0.2, 0.2, 1.0)
        scene.world = w
        if hasattr(scene.eevee, "use_gtao"):
            scene.eevee.use_gtao = name == "plain + AO"
        ours, bare = _ours(img, lamp), _ours(img, lamp)
        eevee_shadow.strip(bare.node_tree)
        for shadows, which, mat in ((False, "branch", ours), (False, "no branch", bare), (True, "branch on", ours),
                                    (True, "ref on", _reference(img)), (False, "ref off", _reference(img))):
            scene.eevee.use_shadows = shadows
            plane.data.materials.clear()
            plane.data.materials.append(mat)
            renders[f"{name}/{which}"] = sc.render(scene)
    np.savez(Path(out) / "worlds.npz", **renders)
    return {"npz": str(Path(out) / "worlds.npz")}


def khronos(out: str, model: str = "NormalTangentMirrorTest") -> dict:
    """A Khronos model (``tests/data/gltf``) converted to the node backend, diffuse only, under
    its test's sun and point lamp with their shadows, against EEVEE's Diffuse BSDF fed the
    model's own textures and Normal Map node (``convert_cases.native_diffuse``), EEVEE's shadows
    on and off; writes ``out``/khronos.npz (keys model/ours|ref/on|off)."""
    from inside_blender import convert_cases as cc
    from perturbed_brdf.blender import material, runtime
    from perturbed_brdf.harness import scene as sc
    scene, ob, s = cc.khronos(model, out, shadows=True)
    scene.render.engine = runtime.eevee_engine()
    scene.eevee.taa_render_samples = 16
    for prop in ("use_raytracing", "use_gtao"):
        if hasattr(scene.eevee, prop):
            setattr(scene.eevee, prop, False)
    original = ob.material_slots[0].material
    ref = cc.native_diffuse(original)
    s.backend = "nodes"
    bpy.context.view_layer.objects.active = ob
    bpy.ops.perturbed_brdf.convert_materials(object_names=ob.name, lights="Sun,Point")
    twin = ob.material_slots[0].material
    cc.diffuse_only(twin)
    renders = {}
    for shadow in (True, False):
        scene.eevee.use_shadows = shadow
        for name, mat in (("ref", ref), ("ours", twin)):
            ob.material_slots[0].material = mat
            renders[f"{model}/{name}/{'on' if shadow else 'off'}"] = sc.render(scene)
    np.savez(Path(out) / "khronos.npz", **renders)
    return {"npz": str(Path(out) / "khronos.npz"),
            "case": json.loads(twin[material.RECORD])["lighting"]["eevee"]}


def routes(out: str, res: int = 96, samples: int = 8) -> dict:
    """Which route serves EEVEE: the sun on the box scene, ours (classic, Blender's radiometry)
    through EEVEE's branch ('branch', the shipped one) and through the Cycles surface that the
    material's own output holds (the branch removed: 'route'), diffuse only and with a highlight
    (ks 0.5, n 40: 'branch spec', 'route spec'), against EEVEE's Diffuse BSDF + Normal Map
    ('ref'), EEVEE's shadows on (and off for the references). Writes ``out``/routes.npz."""
    from perturbed_brdf.blender import eevee_shadow
    from perturbed_brdf.harness import scene as sc
    scene, plane, img = _scene(res, 0.1, samples)
    lamp = _lamp(scene, "sun")
    mats = {"ref": _reference(img), "branch": _ours(img, lamp), "route": _ours(img, lamp),
            "branch spec": _ours(img, lamp, ks=0.5, exponent=40.0), "route spec": _ours(img, lamp, ks=0.5, exponent=40.0)}
    for name in ("route", "route spec"):
        eevee_shadow.strip(mats[name].node_tree)  # EEVEE renders the material's own output: the Cycles surface
    renders = {}
    for shadow in (True, False):
        scene.eevee.use_shadows = shadow
        for name, mat in mats.items():
            if not shadow and name not in ("ref", "branch spec"):
                continue
            plane.data.materials.clear()
            plane.data.materials.append(mat)
            renders[f"sun/{name}/{'on' if shadow else 'off'}"] = sc.render(scene)
    np.savez(Path(out) / "routes.npz", **renders)
    return {"npz": str(Path(out) / "routes.npz"), "res": res, "half": HALF,
            "box": {"centre": BOX_CENTRE, "edge": EDGE}}
