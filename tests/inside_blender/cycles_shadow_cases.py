"""Cycles shadow checks for ``tests/test_cycles_shadows.py``: the box on a relief plane of
``eevee_shadow_cases``, rendered in Cycles (SVM, the shader program of every GPU, on the CPU).

Per lamp type, shadows on (the lamp's Cast Shadow) and off:

* ``ref``: Cycles' own Diffuse BSDF + Normal Map on the normal map (read Closest);
* ``ours``: the node material, exact method, diffuse only, on the offset map baked from it;
* ``spec``: the same with a highlight (specular 0.5, exponent 40), and ``osl``: the OSL backend
  with that highlight (its own shadow rays, in Cycles OSL), the reference for it.

The renders go to an ``.npz``; the test judges them (its masks and error measures are its own)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import bpy
import mathutils
import numpy as np

from inside_blender import eevee_shadow_cases as ee

KS, EXPONENT = 0.5, 40.0


def _scene(res: int, samples: int):
    """The box scene in Cycles: ``samples`` a pixel, no bounces (direct light only, as the
    material models), a black world (its Background node black too: a new world uses nodes
    from 4.2 on, default grey), linear output."""
    from perturbed_brdf.harness import scene as sc
    scene, plane, img = ee._scene(res, 0.1)
    sc.cycles_settings(scene, osl=False, samples=samples, width=res, height=res, filter_width=1.5)
    if scene.world.node_tree is not None:
        scene.world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    return scene, plane, img


def _offset_image(normal_img):
    """The offset map of the scene's normal map (the core's bake), as a float image."""
    from perturbed_brdf.core import bake, contract
    from perturbed_brdf.harness import scene as sc
    n = ee.relief_normals(amplitude=0.1) * 2.0 - 1.0
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return sc.float_image("Relief offsets", bake.encode_layout(n, contract.DEFAULTS["Layout"]))


def _ours(offset_img, lamp, backend: str = "nodes", ks: float = 0.0, exponent: float = 1.0):
    """The exact method on ``offset_img``, wired to ``lamp``; the plane is scaled unevenly
    (2, 2, 1), so the frame is Blender's Normal Map node's, as Create Material builds it."""
    from perturbed_brdf.blender import material, wiring
    plane = bpy.data.objects["Relief"]
    sockets = material.settings_to_sockets("exact", layout=material.contract.DEFAULTS["Layout"],
                                           light_type=lamp.data.type.lower(), Exponent=exponent, Ambient=0.0,
                                           DiffuseColor=(ee.KD,) * 3, SpecularColor=(ks,) * 3,
                                           ObjectScale=int(material.uneven_scale([plane])))
    mat, node = material.shader_material(f"Perturbed BRDF ({backend})", backend=backend, offset_image=offset_img,
                                         closest=True, sockets=sockets)
    node[material.ROLE] = "lamp"
    mat[material.RECORD] = json.dumps({"backend": backend, "method": "exact"})
    wiring.wire_lights(mat, [lamp], scene=bpy.context.scene)
    return mat


def _render(scene, plane, mat, osl: bool = False):
    from perturbed_brdf.harness import scene as sc
    plane.data.materials.clear()
    plane.data.materials.append(mat)
    scene.cycles.shading_system = osl
    return sc.render(scene)


def box_on_plane(out: str, kinds=("sun", "point", "spot", "area"), res: int = 96, samples: int = 16) -> dict:
    """Per lamp type, 'kind/{ref,ours,spec,osl}/{on,off}'; for the sun also 'sun/ours/stale'
    (ours with the emission surface a material of before the Cycles surface had, the power
    check). Writes ``out``/box_on_plane.npz; returns the wiring's Cycles cases."""
    from perturbed_brdf.blender import wiring
    scene, plane, img = _scene(res, samples)
    offsets = _offset_image(img)
    renders, cases, lamps = {}, {}, []
    for kind in kinds:
        for ob in lamps:
            ob.hide_render = True
        lamp = ee._lamp(scene, kind)
        lamp.data.shadow_soft_size = 0.0 if kind != "area" else lamp.data.shadow_soft_size
        if kind == "sun":
            lamp.data.angle = 0.0
        if kind == "area":
            lamp.data.size = 0.05
        lamps.append(lamp)
        for shadow in (True, False):
            lamp.data.use_shadow = shadow
            mats = {"ref": ee._reference(img), "ours": _ours(offsets, lamp),
                    "spec": _ours(offsets, lamp, ks=KS, exponent=EXPONENT),
                    "osl": _ours(offsets, lamp, "osl", ks=KS, exponent=EXPONENT)}
            if shadow:
                cases[kind] = json.loads(mats["ours"][wiring.RECORD])["lighting"]["cycles"]
            for name, mat in mats.items():
                renders[f"{kind}/{name}/{'on' if shadow else 'off'}"] = _render(scene, plane, mat, name == "osl")
        lamp.data.use_shadow = True
        if kind == "sun":
            stale = _ours(offsets, lamp)
            ee.emission_surface(stale)
            renders["sun/ours/stale"] = _render(scene, plane, stale)
    np.savez(Path(out) / "box_on_plane.npz", **renders)
    return {"npz": str(Path(out) / "box_on_plane.npz"), "cases": cases, "res": res, "half": ee.HALF,
            "box": {"centre": ee.BOX_CENTRE, "edge": ee.EDGE}}


def soft(out: str, res: int = 96, samples: int = 64) -> dict:
    """Penumbrae: a sun of 5 degrees and a point lamp of radius 0.2 m, ours (nodes, with the
    highlight) against the OSL backend with the same lamp; writes ``out``/soft.npz."""
    scene, plane, img = _scene(res, samples)
    offsets = _offset_image(img)
    renders, lamps = {}, []
    for kind, setting in (("sun", ("angle", math.radians(5.0))), ("point", ("shadow_soft_size", 0.2))):
        for ob in lamps:
            ob.hide_render = True
        lamp = ee._lamp(scene, kind)
        setattr(lamp.data, *setting)
        lamps.append(lamp)
        for shadow in (True, False):
            lamp.data.use_shadow = shadow
            for name, backend in (("spec", "nodes"), ("osl", "osl")):
                mat = _ours(offsets, lamp, backend, ks=KS, exponent=EXPONENT)
                renders[f"{kind}/{name}/{'on' if shadow else 'off'}"] = _render(scene, plane, mat, backend == "osl")
    np.savez(Path(out) / "soft.npz", **renders)
    return {"npz": str(Path(out) / "soft.npz"), "res": res, "half": ee.HALF,
            "box": {"centre": ee.BOX_CENTRE, "edge": ee.EDGE}}


def two_lamps(out: str, res: int = 96, samples: int = 256) -> dict:
    """A sun and a point lamp from opposite sides of the box (each one's shadow in the other's
    light), ours with the highlight wired to both against the OSL backend wired to both, and
    diffuse only against Cycles' Diffuse BSDF; ``samples`` a pixel (Cycles samples one lamp a
    path for a BSDF). Writes ``out``/two_lamps.npz (keys 'two/{ref,ours,spec,osl}/{on,off}')."""
    scene, plane, img = _scene(res, samples)
    offsets = _offset_image(img)
    sun, point = ee._lamp(scene, "sun"), ee._lamp(scene, "point")
    sun.data.angle, point.data.shadow_soft_size = 0.0, 0.0
    point.location = (-ee.LAMP_AT[0], -ee.LAMP_AT[1], ee.LAMP_AT[2])
    renders, case = {}, ""
    for shadow in (True, False):
        sun.data.use_shadow = point.data.use_shadow = shadow
        mats = {"ref": ee._reference(img), "ours": _ours(offsets, sun),
                "spec": _ours(offsets, sun, ks=KS, exponent=EXPONENT),
                "osl": _ours(offsets, sun, "osl", ks=KS, exponent=EXPONENT)}
        for name in ("ours", "spec", "osl"):
            _wire(mats[name], [sun, point])
        if shadow:
            case = json.loads(mats["spec"]["perturbed_brdf"])["lighting"]["cycles"]
        for name, mat in mats.items():
            renders[f"two/{name}/{'on' if shadow else 'off'}"] = _render(scene, plane, mat, name == "osl")
    np.savez(Path(out) / "two_lamps.npz", **renders)
    return {"npz": str(Path(out) / "two_lamps.npz"), "case": case, "res": res, "half": ee.HALF,
            "box": {"centre": ee.BOX_CENTRE, "edge": ee.EDGE}}


def _wire(mat, lamps, world_ambient: bool = True):
    from perturbed_brdf.blender import wiring
    wiring.wire_lights(mat, lamps, scene=bpy.context.scene, world_ambient=world_ambient)


def world(out: str, res: int = 96, samples: int = 256, grey: float = 0.3) -> dict:
    """A plain grey world (``grey``) and the sun: ours with its world-compensated Cycles surface
    ('spec'), the same without the compensation ('naive': emission A alone), the OSL backend
    ('osl', the world as a constant ambient), and diffuse only: ours ('ours') against Cycles'
    Diffuse BSDF ('ref'), which the world lights with its occlusion as ours is. Shadows on and
    off; writes ``out``/world.npz (keys 'world/{name}/{on,off}')."""
    scene, plane, img = _scene(res, samples)
    scene.world.node_tree.nodes["Background"].inputs["Color"].default_value = (grey, grey, grey, 1.0)
    offsets = _offset_image(img)
    sun = ee._lamp(scene, "sun")
    sun.data.angle = 0.0
    renders = {}
    for shadow in (True, False):
        sun.data.use_shadow = shadow
        mats = {"ref": ee._reference(img), "ours": _ours(offsets, sun),
                "spec": _ours(offsets, sun, ks=KS, exponent=EXPONENT),
                "naive": _ours(offsets, sun, ks=KS, exponent=EXPONENT),
                "osl": _ours(offsets, sun, "osl", ks=KS, exponent=EXPONENT)}
        _uncompensated(mats["naive"])
        for name, mat in mats.items():
            renders[f"world/{name}/{'on' if shadow else 'off'}"] = _render(scene, plane, mat, name == "osl")
    np.savez(Path(out) / "world.npz", **renders)
    return {"npz": str(Path(out) / "world.npz"), "res": res, "half": ee.HALF,
            "box": {"centre": ee.BOX_CENTRE, "edge": ee.EDGE}}


def _uncompensated(mat) -> None:
    """The Cycles surface's emission fed the material's ambient alone (no ``- r Aw``)."""
    from perturbed_brdf.blender import shadowed_surface, wiring
    tree = mat.node_tree
    em = next((n for n in tree.nodes if n.get(wiring.ROLE) == shadowed_surface.CYCLES_ROLE
               and n.bl_idname == "ShaderNodeEmission"), None)
    if em is not None:
        tree.links.new(wiring.managed(tree, "lamp")[0].outputs["AmbientLight"], em.inputs["Color"])


def rebuilt(out: str) -> dict:
    """A node material of a version before the Cycles surface (its group without the
    ``CyclesIrradiance`` output), re-wired: the case before and after, and whether the group
    has the output again."""
    scene, plane, img = _scene(32, 1)
    sun = ee._lamp(scene, "sun")
    mat = _ours(_offset_image(img), sun)
    group = next(n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeGroup").node_tree
    group.interface.remove(next(i for i in group.interface.items_tree if i.name == "CyclesIrradiance"))
    _wire(mat, [sun])  # wiring.refresh rebuilds it, as Wire Lights does after an upgrade
    group = next(n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeGroup").node_tree
    return {"case": json.loads(mat["perturbed_brdf"])["lighting"]["cycles"],
            "has_output": any(i.name == "CyclesIrradiance" for i in group.interface.items_tree)}


def khronos(out: str, backend: str, model: str = "NormalTangentTest") -> dict:
    """A Khronos model (``tests/data/gltf``) converted to ``backend``, its test's sun casting
    shadows (the point lamp not), rendered lamp by lamp and summed (one exact sample each,
    ``convert_cases.khronos``), the sun's shadow on and off. Writes ``out``/khronos_BACKEND.npz
    (keys 'on', 'off'); returns the wiring's Cycles case."""
    from inside_blender import convert_cases as cc
    scene, ob, s = cc.khronos(model, out, shadows=True)
    sun, point = scene.objects["Sun"], scene.objects["Point"]
    point.data.use_shadow = False
    s.backend = backend
    bpy.context.view_layer.objects.active = ob
    bpy.ops.perturbed_brdf.convert_materials(object_names=ob.name, lights="Sun,Point")
    twin = ob.material_slots[0].material
    case = json.loads(twin["perturbed_brdf"])["lighting"]["cycles"]
    scene.cycles.shading_system = backend == "osl"
    renders = {}
    for shadow in (True, False):
        sun.data.use_shadow = shadow
        bpy.context.view_layer.update()  # the lamp handler re-wires (lamp_sync)
        renders["on" if shadow else "off"] = cc.native_sum(scene, [sun, point], f"{out}/{backend}_{shadow}.exr")
    path = Path(out) / f"khronos_{backend}.npz"
    np.savez(path, **renders)
    return {"npz": str(path), "case": case}


def cost(out: str, rounds: int = 5, res: int = 256, samples: int = 64, threads: int = 2) -> dict:
    """Render times (s) of the box scene (its plane's scale applied) under the sun in Cycles SVM,
    interleaved round by round:
    ours shadowed (the Cycles surface) and unshadowed (its emission surface), diffuse only, and
    Cycles' Diffuse BSDF + Normal Map; classic (Blender's Normal Map node in our lighting) shadowed
    beside them, like for like. The first render of each is a warm-up, not timed."""
    import time
    from perturbed_brdf.blender import material
    scene, plane, img = _scene(res, samples)
    scene.render.threads_mode, scene.render.threads = "FIXED", threads
    # the plane's scale applied, as an asset's usually is: no object-scale frame in the timing
    plane.data.transform(mathutils.Matrix.Diagonal((*plane.scale, 1.0)))
    plane.scale = (1.0, 1.0, 1.0)
    offsets = _offset_image(img)
    sun = ee._lamp(scene, "sun")
    sun.data.angle = 0.0
    classic = ee._ours(img, sun)  # classic on Blender's Normal Map node (eevee_shadow_cases)
    unshadowed, plus_diffuse = _ours(offsets, sun), _ours(offsets, sun)
    ee.emission_surface(unshadowed)
    ee.emission_surface(plus_diffuse)
    _add_white_diffuse(plus_diffuse)
    mats = {"exact shadowed": _ours(offsets, sun), "exact unshadowed": unshadowed, "classic shadowed": classic,
            "Diffuse BSDF + Normal Map": ee._reference(img),
            # where the time goes: the camera rays alone, Cycles' light sampling alone, and the
            # unshadowed exact material beside a closure that makes Cycles sample the lamp
            "constant emission": _plain("ShaderNodeEmission"), "white Diffuse BSDF": _plain("ShaderNodeBsdfDiffuse"),
            "exact unshadowed + a white Diffuse BSDF": plus_diffuse}
    times = {k: [] for k in mats}
    for r in range(rounds + 1):
        for name, mat in mats.items():
            plane.data.materials.clear()
            plane.data.materials.append(mat)
            t0 = time.perf_counter()
            bpy.ops.render.render()
            if r:
                times[name].append(time.perf_counter() - t0)
    return {"times_s": times, "res": res, "samples": samples, "threads": threads,
            "case": json.loads(classic[material.RECORD])["lighting"]["cycles"]}


def _plain(idname: str):
    """A material of one shader node (white) into its output."""
    mat = bpy.data.materials.new(idname)
    if mat.node_tree is None:
        mat.use_nodes = True
    t = mat.node_tree
    t.nodes.clear()
    node, out = t.nodes.new(idname), t.nodes.new("ShaderNodeOutputMaterial")
    t.links.new(node.outputs[0], out.inputs["Surface"])
    return mat


def _add_white_diffuse(mat) -> None:
    """A nearly black Diffuse BSDF added to the material's surface: Cycles then samples the
    lamp and traces its shadow ray, while the material's own nodes stay as they were."""
    from perturbed_brdf.blender import wiring
    t = mat.node_tree
    into = wiring.surface_input(t, wiring.material_output(t))
    before = into.links[0].from_socket
    diffuse, add = t.nodes.new("ShaderNodeBsdfDiffuse"), t.nodes.new("ShaderNodeAddShader")
    diffuse.inputs["Color"].default_value = (0.001, 0.001, 0.001, 1.0)
    t.links.new(before, add.inputs[0])
    t.links.new(diffuse.outputs["BSDF"], add.inputs[1])
    t.links.new(add.outputs["Shader"], into)


def light_linked(out: str) -> dict:
    """A material wired to the sun, then Wire Lights asked for a lamp with light linking (its
    receiver collection set): the error, and whether the material changed (record, node names,
    links)."""
    from perturbed_brdf.blender import wiring
    scene, plane, img = _scene(32, 1)
    sun = ee._lamp(scene, "sun")
    mat = _ours(_offset_image(img), sun)
    point = ee._lamp(scene, "point")
    point.light_linking.receiver_collection = bpy.data.collections.new("Lit by the point lamp")

    def state():
        t = mat.node_tree
        return [mat["perturbed_brdf"], sorted(n.name for n in t.nodes),
                sorted((lk.from_node.name, lk.from_socket.identifier, lk.to_node.name, lk.to_socket.identifier)
                       for lk in t.links)]
    before = state()
    try:
        wiring.wire_lights(mat, [sun, point], scene=scene)
        error = ""
    except ValueError as e:
        error = str(e)
    return {"error": error, "unchanged": state() == before, "linked": wiring.light_linked(point),
            "sun_linked": wiring.light_linked(sun)}
