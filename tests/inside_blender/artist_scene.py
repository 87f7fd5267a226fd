"""The artist's scene: the material as an artist meets it, held against Blender's own nodes.

Everything goes through the *installed* extension's operators (``bpy.ops.perturbed_brdf.*``,
registered by ``bl_ext.user_default.perturbed_brdf``), on the objects an artist has: the
default cube (seams, rotated), a smooth UV sphere, a plane with mirrored U, a plane whose
second UV map is the active one, a ground plane under a box. The independent reference is
Cycles' own Diffuse BSDF fed by Blender's Normal Map node from the same baked normal map
(``native``), lit by the same Blender lamps: the material's classic method, diffuse only
(specular black, no ambient), must give the same pixels.

Lamps are made exact for one sample: point and spot radius 0, sun angle 0 (Blender's default
soft lamps only add noise to both sides). The area lamp needs many samples on the native side.
Each function returns plain numbers for ``tests/test_artist_scene.py`` and
``scripts/artist_table.py``.
"""
from __future__ import annotations

import importlib
import json
import math

import bpy
import mathutils
import numpy as np

EXT = "bl_ext.user_default.perturbed_brdf"
N = 96
KD = (0.7, 0.6, 0.5)


def ext(module: str = ""):
    """A module of the installed extension (never the development tree)."""
    return importlib.import_module(EXT + ("." + module if module else ""))


# ------------------------------------------------------------------------------ building

def fresh(out: str):
    """An empty scene with the bumps height map baked (packed), Cycles CPU, 1 exact sample."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    exact_cycles(scene, N)
    y, x = (np.mgrid[0:N, 0:N] + 0.5) / N
    h = 0.5 + 0.35 * np.sin(2 * np.pi * 3 * x) * np.sin(2 * np.pi * 2 * y)
    img = bpy.data.images.new("bumps", N, N, float_buffer=True)
    img.colorspace_settings.name = "Non-Color"
    img.pixels.foreach_set(np.concatenate([np.repeat(h[..., None], 3, -1), np.ones((N, N, 1))], -1)
                           .astype(np.float32).ravel())
    s = scene.perturbed_brdf
    s.source_kind, s.image, s.source, s.strength = "IMAGE", img, "height", 6.0
    s.layout, s.format, s.output_dir = "cos_sin_tilt", "exr", out
    r = bpy.ops.perturbed_brdf.bake_offset_map()
    assert r == {"FINISHED"}, r
    s.method, s.diffuse_color, s.specular_color, s.ambient = "classic", KD, (0.0, 0.0, 0.0), 0.0
    s.world_ambient = False
    return scene, s


def exact_cycles(scene, size: int) -> None:
    """Cycles on the CPU, one exact sample at the pixel centre, no bounces, ``size`` px square,
    linear float output, a black world."""
    scene.render.engine = "CYCLES"
    c = scene.cycles
    c.device, c.samples, c.use_denoising, c.use_adaptive_sampling = "CPU", 1, False, False
    c.pixel_filter_type, c.filter_width, c.max_bounces = "BOX", 0.01, 0
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.view_settings.view_transform = "Standard"
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    world = bpy.data.worlds.new("Black")
    if world.node_tree is None and hasattr(world, "use_nodes"):
        world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0, 0, 0, 1)
    scene.world = world


def camera(scene, location, rotation_deg, scale: float) -> None:
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.type, cam.data.ortho_scale = "ORTHO", scale
    cam.location, cam.rotation_euler = location, tuple(math.radians(a) for a in rotation_deg)
    scene.collection.objects.link(cam)
    scene.camera = cam


def lamp(kind: str, location=(0, 0, 0), rotation_deg=(0, 0, 0), energy: float = 1.0, name: str | None = None,
         **props):
    data = bpy.data.lights.new(name or kind.title(), kind)
    data.energy = energy
    if kind == "SUN":
        data.angle = 0.0
    elif kind in ("POINT", "SPOT"):
        data.shadow_soft_size = 0.0
    for k, v in props.items():
        setattr(data, k, v)
    ob = bpy.data.objects.new(name or kind.title(), data)
    ob.location, ob.rotation_euler = location, tuple(math.radians(a) for a in rotation_deg)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def three_lamps():
    """A sun, a point and a spot lamp, as an artist would light a turntable."""
    return [lamp("SUN", rotation_deg=(35, -20, 0), energy=2.0),
            lamp("POINT", (1.2, -0.8, 1.6), energy=60.0),
            lamp("SPOT", (-0.9, -1.0, 2.0), (30, 0, -40), energy=150.0, spot_size=math.radians(70),
                 spot_blend=0.3)]


def mesh(kind: str):
    """The artist's objects: cube (seams, rotated), smooth UV sphere, mirrored-U plane,
    two-UV plane (a rotated second map active, the first rendering)."""
    if kind == "cube":
        bpy.ops.mesh.primitive_cube_add(size=1.2, rotation=tuple(math.radians(a) for a in (25, 15, 35)))
    elif kind == "sphere":
        bpy.ops.mesh.primitive_uv_sphere_add(radius=0.9, segments=48, ring_count=24)
        bpy.ops.object.shade_smooth()
    else:
        bpy.ops.mesh.primitive_plane_add(size=2.0)
    ob = bpy.context.active_object
    me = ob.data
    if kind == "mirrored_plane":
        for d in me.uv_layers[0].data:
            d.uv = (1.0 - d.uv[0], d.uv[1])
    if kind == "two_uv_plane":
        rot = me.uv_layers.new(name="Rotated")
        for d in rot.data:
            u, v = d.uv
            d.uv = (1.0 - v, u)
        me.uv_layers.active = rot
        me.uv_layers[0].active_render = True
    return ob


def ours(ob, s, backend: str, lamps: list) -> None:
    """Create Material + Wire Lights on ``ob`` through the operators."""
    s.backend = backend
    r = bpy.ops.perturbed_brdf.create_material(object_name=ob.name)
    assert r == {"FINISHED"}, r
    names = ",".join(o.name for o in lamps)
    r = bpy.ops.perturbed_brdf.wire_lights(object_name=ob.name, lights=names)
    assert r == {"FINISHED"}, r
    bpy.context.scene.cycles.shading_system = backend == "osl"


def native(ob, s) -> bpy.types.Material:
    """The reference: Diffuse BSDF (kd) with Blender's Normal Map node on the baked normal map."""
    mat = bpy.data.materials.new(f"native {ob.name}")
    if mat.node_tree is None:
        mat.use_nodes = True
    t = mat.node_tree
    t.nodes.clear()
    tex = t.nodes.new("ShaderNodeTexImage")
    tex.image, tex.interpolation = s.normal_image, "Linear"
    uv = t.nodes.new("ShaderNodeUVMap")  # "": the render map, as the add-on's material
    nm = t.nodes.new("ShaderNodeNormalMap")
    d = t.nodes.new("ShaderNodeBsdfDiffuse")
    d.inputs["Color"].default_value = (*KD, 1.0)
    out = t.nodes.new("ShaderNodeOutputMaterial")
    t.links.new(uv.outputs["UV"], tex.inputs["Vector"])
    t.links.new(tex.outputs["Color"], nm.inputs["Color"])
    t.links.new(nm.outputs["Normal"], d.inputs["Normal"])
    t.links.new(d.outputs["BSDF"], out.inputs["Surface"])
    return mat


def show(ob, mat) -> None:
    ob.material_slots[0].material = mat


def native_sum(scene, lamps: list, path: str) -> np.ndarray:
    """The render lit by ``lamps``, one lamp at a time, summed: with several lamps Cycles
    samples one per path for the BSDFs it lights (the sum is exact in one sample; their mixture
    is not)."""
    total = 0.0
    for i, lp in enumerate(lamps):
        hidden = [(o, o.hide_render) for o in lamps if o is not lp]
        for o, _ in hidden:
            o.hide_render = True
        total = total + render(scene, path.replace(".exr", f"_{i}.exr"))
        for o, h in hidden:
            o.hide_render = h
    return total


def render(scene, path: str, samples: int = 1) -> np.ndarray:
    scene.cycles.samples = samples
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(path)
    px = np.array(img.pixels[:], np.float64).reshape(img.size[1], img.size[0], 4)
    bpy.data.images.remove(img)
    return px[..., :3]


def mask_of(scene, ob, path: str) -> np.ndarray:
    """Pixels that show ``ob`` (white holdout-free emission render of it alone)."""
    keep = [(o, o.hide_render) for o in scene.objects if o.type == "MESH" and o is not ob]
    for o, _ in keep:
        o.hide_render = True
    m = bpy.data.materials.new("white")
    if m.node_tree is None:
        m.use_nodes = True
    t = m.node_tree
    t.nodes.clear()
    em = t.nodes.new("ShaderNodeEmission")
    out = t.nodes.new("ShaderNodeOutputMaterial")
    t.links.new(em.outputs[0], out.inputs[0])
    old = ob.material_slots[0].material
    show(ob, m)
    osl = scene.cycles.shading_system
    scene.cycles.shading_system = False
    px = render(scene, path)
    scene.cycles.shading_system = osl
    show(ob, old)
    for o, h in keep:
        o.hide_render = h
    return px[..., 0] > 0.5


def compare(a: np.ndarray, b: np.ndarray, where: np.ndarray, floor: float = 0.02) -> dict:
    """Per-pixel agreement of renders ``a`` (ours) and ``b`` (native) over ``where``: RMSE, the
    largest relative error where the native pixel is lit above ``floor``, and its 99th percentile."""
    d = (a - b)[where]
    lit = where & (b.max(-1) > floor)
    rel = (np.abs(a - b).max(-1) / np.maximum(b.max(-1), 1e-12))[lit]
    return {"rmse": float(np.sqrt(np.mean(d ** 2))) if d.size else 0.0,
            "max_rel": float(rel.max()) if rel.size else 0.0,
            "p99_rel": float(np.percentile(rel, 99)) if rel.size else 0.0,
            "over_1pct": int((rel > 0.01).sum()),
            "pixels": int(where.sum()), "lit": int(lit.sum()), "mean": float(b[where].mean()) if d.size else 0.0}


# ------------------------------------------------------------------------------ the cases

def objects(out: str, backend: str = "osl") -> dict:
    """Front faces: each object under a sun, a point and a spot lamp; ours vs native."""
    res = {}
    for kind in ("cube", "sphere", "mirrored_plane", "two_uv_plane"):
        scene, s = fresh(f"{out}/{kind}")
        camera(scene, (0, 0, 6), (0, 0, 0), 2.4)
        ob = mesh(kind)
        lamps = three_lamps()
        ours(ob, s, backend, lamps)
        # an object that can shadow itself gets Cycles' shadowed surface on the node backend,
        # whose lamps Cycles samples one per path, as native's: summed lamp by lamp like native
        got = native_sum(scene, lamps, f"{out}/{kind}_{backend}.exr") if backend != "osl" else \
            render(scene, f"{out}/{kind}_{backend}.exr")
        mat = ob.material_slots[0].material
        show(ob, native(ob, s))
        scene.cycles.shading_system = False
        want = native_sum(scene, lamps, f"{out}/{kind}_native.exr")
        show(ob, mat)
        res[kind] = compare(got, want, mask_of(scene, ob, f"{out}/{kind}_mask.exr"))
    return res


def back_face(out: str, backend: str = "osl") -> dict:
    """A plane seen from below, lit from below: Blender's Normal Map node negates the front
    side's normal there, and so must the material."""
    scene, s = fresh(out)
    camera(scene, (0, 0, -6), (180, 0, 0), 2.4)
    ob = mesh("plane")
    lamps = [lamp("SUN", rotation_deg=(150, 20, 0), energy=2.0), lamp("POINT", (0.6, 0.4, -1.4), energy=50.0)]
    ours(ob, s, backend, lamps)
    got = render(scene, f"{out}/back_{backend}.exr")
    show(ob, native(ob, s))
    scene.cycles.shading_system = False
    want = native_sum(scene, lamps, f"{out}/back_native.exr")
    return compare(got, want, mask_of(scene, ob, f"{out}/back_mask.exr"))


def lamp_types(out: str, backend: str = "osl") -> dict:
    """Diffuse against Cycles' Diffuse BSDF per lamp type, alone on the plane (area: 512
    native samples, its point-from-the-centre approximation measured)."""
    res = {}
    for name, kind, args, kw in (
            ("sun", "SUN", ((0, 0, 0), (40, 10, 0)), {"energy": 3.0}),
            ("point", "POINT", ((0.4, 0.2, 1.5), (0, 0, 0)), {"energy": 100.0}),
            ("spot", "SPOT", ((0.3, -0.2, 1.5), (15, 0, 0)), {"energy": 200.0, "spot_size": math.radians(55),
                                                             "spot_blend": 0.4}),
            ("area", "AREA", ((0.3, -0.2, 1.5), (15, 0, 0)), {"energy": 100.0, "size": 0.3}),
            ("area_large", "AREA", ((0.3, -0.2, 1.5), (15, 0, 0)), {"energy": 100.0, "size": 1.0})):
        scene, s = fresh(f"{out}/{name}")
        camera(scene, (0, 0, 6), (0, 0, 0), 2.0)
        ob = mesh("plane")
        lp = lamp(kind, *args, **kw)
        ours(ob, s, backend, [lp])
        light = json.loads(ob.active_material["perturbed_brdf"])["lighting"]
        got = render(scene, f"{out}/{name}_{backend}.exr")
        show(ob, native(ob, s))
        scene.cycles.shading_system = False
        want = render(scene, f"{out}/{name}_native.exr", samples=512 if kind == "AREA" else 1)
        r = compare(got, want, np.ones(got.shape[:2], bool))
        r["mean_ratio"] = float(got.mean() / want.mean())
        r["shadows"], r["built"] = light["lamps"][0]["shadows"], light["built"]
        res[name] = r
    return res


def shadows(out: str, backend: str = "osl") -> dict:
    """A box over a ground plane, lit by a sun, then by a point lamp: the pixels in shadow
    (under half of the same render with the box hidden), ours against native; then Cast
    Shadow off, followed by the drivers."""
    res = {}
    for name, kind, args, kw, below in (
            ("sun", "SUN", ((0, 0, 0), (30, 20, 0)), {"energy": 3.0}, False),
            ("point", "POINT", ((-0.8, 0.9, 1.8), (0, 0, 0)), {"energy": 80.0}, False),
            ("sun_below", "SUN", ((0, 0, 0), (150, 20, 0)), {"energy": 3.0}, True)):  # the back face
        scene, s = fresh(f"{out}/{name}")
        z = -1.0 if below else 1.0
        camera(scene, (0, 0, 8 * z), (180 if below else 0, 0, 0), 4.0)
        ground = mesh("plane")
        ground.data.transform(mathutils.Matrix.Scale(2.0, 4))  # scaled in its mesh (see README)
        bpy.ops.mesh.primitive_cube_add(size=0.6, location=(0.2, 0.1, 0.7 * z))
        box = bpy.context.active_object
        box.visible_camera = False  # it casts its shadow; the camera sees the ground under it
        lp = lamp(kind, *args, **kw)
        ours(ground, s, backend, [lp])
        rec = json.loads(ground.active_material["perturbed_brdf"])
        mine = ground.material_slots[0].material
        got, want = {}, {}
        for hidden in (False, True):
            box.hide_render = hidden
            show(ground, mine)
            scene.cycles.shading_system = backend == "osl"
            got[hidden] = render(scene, f"{out}/{name}_{backend}_{hidden}.exr")
            show(ground, native(ground, s))
            scene.cycles.shading_system = False
            want[hidden] = render(scene, f"{out}/{name}_native_{hidden}.exr")
        box.hide_render = False
        r = border(got[False] / np.maximum(got[True], 1e-9), want[False] / np.maximum(want[True], 1e-9))
        r["compare"] = compare(got[False], want[False], np.ones(got[False].shape[:2], bool))
        r["shadows"] = rec["lighting"]["lamps"][0]["shadows"]
        # Cast Shadow off: the drivers follow (on both sides the shadow goes)
        lp.data.use_shadow = False
        off_native = render(scene, f"{out}/{name}_native_off.exr")
        show(ground, mine)
        scene.cycles.shading_system = backend == "osl"
        off = render(scene, f"{out}/{name}_{backend}_off.exr")
        r["cast_shadow_off"] = compare(off, off_native, np.ones(off.shape[:2], bool))
        r["cast_shadow_off_vs_unblocked"] = float(np.abs(off - got[True]).max())
        res[name] = r
    return res


def border(ours_ratio: np.ndarray, native_ratio: np.ndarray) -> dict:
    """Shadowed pixels (under half of the unblocked light) of both renders, and how many of
    those that differ lie more than one pixel from the native shadow's edge."""
    sg, sw = ours_ratio.mean(-1) < 0.5, native_ratio.mean(-1) < 0.5
    diff = sg ^ sw
    edge = _dilate(sw) & _dilate(~sw)
    return {"shadowed_native": int(sw.sum()), "shadowed_ours": int(sg.sum()), "differ": int(diff.sum()),
            "differ_off_border": int((diff & ~edge).sum())}


def _dilate(m: np.ndarray) -> np.ndarray:
    out = m.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            out |= np.roll(np.roll(m, dy, 0), dx, 1)
    return out


def _pair(scene, ob, mine, s, backend: str, lamps: list, out: str, tag: str) -> dict:
    """Ours and native (lit by the lamps still there and not hidden) in the current state."""
    show(ob, mine)
    scene.cycles.shading_system = backend == "osl"
    got = render(scene, f"{out}/{tag}_{backend}.exr")
    show(ob, native(ob, s))
    scene.cycles.shading_system = False
    live = [o for o in lamps if o.name in scene.objects and not o.hide_render]
    want = native_sum(scene, live, f"{out}/{tag}_native.exr") if live else 0.0 * got
    show(ob, mine)
    return compare(got, want, np.ones(got.shape[:2], bool))


def _update() -> None:
    """What the UI does after an edit: evaluate the depsgraph (the add-on's handler runs)."""
    bpy.context.view_layer.update()


def lamp_state(out: str, backend: str = "osl") -> dict:
    """The ordinary edits an artist makes to wired lamps, each one followed: hidden for render,
    exposure and colour temperature (4.5 on), renamed, type changed, deleted (from the data,
    and with the Delete operator)."""
    scene, s = fresh(out)
    camera(scene, (0, 0, 6), (0, 0, 0), 2.4)
    ob = mesh("plane")
    sun, point, spot = lamps = three_lamps()
    ours(ob, s, backend, lamps)
    mine = ob.material_slots[0].material
    rt = ext("blender.runtime")
    res = {"wired": _pair(scene, ob, mine, s, backend, lamps, out, "wired")}
    point.hide_render = True
    _update()
    res["hidden"] = _pair(scene, ob, mine, s, backend, lamps, out, "hidden")
    point.hide_render = False
    if rt.light_has("exposure"):
        sun.data.exposure = 1.0
        point.data.use_temperature, point.data.temperature = True, 3200.0
        _update()
        res["exposure_temperature"] = _pair(scene, ob, mine, s, backend, lamps, out, "exptemp")
    spot.name = "Key light"
    _update()
    res["renamed"] = _pair(scene, ob, mine, s, backend, lamps, out, "renamed")
    res["renamed_record"] = json.loads(mine["perturbed_brdf"])["lamps"]
    point.data.type = "SPOT"
    point.data.spot_size, point.data.spot_blend = math.radians(80), 0.2
    point.rotation_euler = (math.radians(-30), math.radians(20), 0)
    _update()
    res["type_changed"] = _pair(scene, ob, mine, s, backend, lamps, out, "retyped")
    bpy.data.objects.remove(sun)
    lamps = [point, spot]
    _update()
    res["deleted_data"] = _pair(scene, ob, mine, s, backend, lamps, out, "deleted")
    for o in scene.objects:
        o.select_set(o is spot)
    bpy.context.view_layer.objects.active = spot
    bpy.ops.object.delete()
    lamps = [point]
    _update()
    res["deleted_operator"] = _pair(scene, ob, mine, s, backend, lamps, out, "deleted_op")
    rec = json.loads(mine["perturbed_brdf"])
    res["record_lamps"] = rec["lamps"]
    res["lamp_nodes"] = sum(n.get("perturbed_brdf_role") == "lamp" for n in mine.node_tree.nodes)
    return res


def world_ambient(out: str, backend: str = "osl") -> dict:
    """A plain-colour world and no other light: the ambient term is kd x world radiance, as
    Cycles' Diffuse BSDF sees an unoccluded uniform sky (native: 256 samples)."""
    scene, s = fresh(out)
    camera(scene, (0, 0, 6), (0, 0, 0), 2.0)
    bg = scene.world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (0.3, 0.45, 0.6, 1.0)
    bg.inputs["Strength"].default_value = 1.5
    ob = mesh("plane")
    dark = lamp("SUN", energy=0.0, name="Dark")  # Wire Lights wants a lamp; this one adds nothing
    s.world_ambient = True
    ours(ob, s, backend, [dark])
    rec = json.loads(ob.active_material["perturbed_brdf"])
    rec_name = ob.active_material.name
    got = render(scene, f"{out}/world_{backend}.exr")
    bg.inputs["Strength"].default_value = 3.0  # the driver follows the world
    got2 = render(scene, f"{out}/world2_{backend}.exr")
    bg.inputs["Strength"].default_value = 1.5
    show(ob, native(ob, s))
    scene.cycles.shading_system = False
    want = render(scene, f"{out}/world_native.exr", samples=256)
    plain = native(ob, s)  # the same Diffuse BSDF without the normal map: no relief
    plain.node_tree.nodes.remove(plain.node_tree.nodes["Normal Map"])
    show(ob, plain)
    want_flat = render(scene, f"{out}/world_native_flat.exr", samples=256)
    flat = np.array(KD) * np.array([0.3, 0.45, 0.6]) * 1.5
    # the world stops being a plain colour: the add-on re-wires to the material's own Ambient
    show(ob, bpy.data.materials[rec_name])
    scene.cycles.shading_system = backend == "osl"
    wt = scene.world.node_tree
    wt.links.new(wt.nodes.new("ShaderNodeTexNoise").outputs["Color"], bg.inputs["Color"])
    _update()
    sky = json.loads(bpy.data.materials[rec_name]["perturbed_brdf"])["lighting"]["ambient"]
    got_sky = render(scene, f"{out}/world_sky_{backend}.exr")
    return {"ambient": rec["lighting"]["ambient"], "ambient_after_sky": sky,
            "ours_after_sky_mean": float(got_sky.mean()), "ours_mean": got.mean((0, 1)).tolist(),
            "native_mean": want.mean((0, 1)).tolist(), "expected": flat.tolist(),
            "native_flat_mean": want_flat.mean((0, 1)).tolist(),
            "ratio": (got.mean((0, 1)) / want.mean((0, 1))).tolist(),
            "doubled": float((got2.mean() / got.mean()))}


def run_all(out: str, backend: str) -> dict:
    """Every case on one backend (what the test and ``scripts/artist_table.py`` read)."""
    cases = {"objects": objects, "back_face": back_face, "lamp_types": lamp_types, "shadows": shadows,
             "lamp_state": lamp_state, "world_ambient": world_ambient}
    res = {name: fn(f"{out}/{name}", backend) for name, fn in cases.items()}
    res["blender"] = bpy.app.version_string
    return res
