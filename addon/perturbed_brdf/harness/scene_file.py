"""A user's scene file as ``compare --scene-file`` takes it.

Opened as it is (a .blend, or a .glb / .gltf through Blender's bundled importer); every material
on a mesh converted once per variant by the add-on's converter (``blender.convert``), the twins
named ``MATERIAL [VARIANT]``; a variant shown by pointing every slot at its twins (``show``);
the file's camera, frame, size and samples set for deterministic renders (``prepare``); and a
flat-colour render that says which material each pixel shows (``material_ids``).
"""
from __future__ import annotations

import json
from pathlib import Path

import bpy

from ..blender import convert, material, runtime, wiring
from ..core import choice, lamps as core_lamps
from . import scenes
from .attribution import ID_BLUE, ID_GREEN

#: Custom property on a twin: the variant it was made for.
VARIANT = "perturbed_brdf_variant"


class SceneFileError(ValueError):
    """A scene file or option that cannot be compared; the message is one line."""


def open_scene(path: Path) -> bpy.types.Scene:
    """Open ``path`` in this process: a .blend as it is, anything else (.glb, .gltf: the
    callers check the suffix) through the glTF importer into an empty scene."""
    path = Path(path)
    if path.suffix.lower() == ".blend":
        try:
            bpy.ops.wm.open_mainfile(filepath=str(path))
        except RuntimeError as e:
            raise SceneFileError(f"{path}: cannot open it: {str(e).strip().splitlines()[-1]}") from None
    else:
        import addon_utils
        bpy.ops.wm.read_factory_settings(use_empty=True)
        addon_utils.enable("io_scene_gltf2", default_set=True)
        try:
            ok = bpy.ops.import_scene.gltf(filepath=str(path)) == {"FINISHED"}
        except RuntimeError:
            ok = False
        if not ok:
            raise SceneFileError(f"{path}: the glTF importer could not read it")
    runtime.setup()
    return bpy.context.scene


def ensure_registered() -> None:
    """The add-on's classes and scene settings (once per process; opening a file keeps them)."""
    if not hasattr(bpy.types.Scene, "perturbed_brdf"):
        from ..blender import addon
        addon.register()


def slots(scene) -> list[tuple]:
    """(object, slot index, material) of every filled slot of every mesh object in ``scene``."""
    return [(o, i, sl.material) for o in scene.objects if o.type == "MESH"
            for i, sl in enumerate(o.material_slots) if sl.material is not None]


def lamps_of(scene) -> list:
    """The lamps that render: what the converted materials are wired to."""
    return [o for o in scene.objects if o.type == "LIGHT" and not o.hide_render]


#: The converter's backend for each engine the comparison renders in (the auto backend's choice:
#: EEVEE runs no OSL).
BACKEND = scenes.ENGINE_BACKEND


def convert_all(scene, variants: list[dict], folder: Path, engine: str = "cycles") -> dict:
    """Every material on a mesh converted for every variant of ``variants`` (``compare.plan``
    rows; ``native`` needs none), by ``BACKEND[engine]``. Returns ``converted`` (names),
    ``left`` (name -> reason, the converter's), ``twins`` (variant -> material -> twin) and
    ``failed`` (variant -> reason)."""
    mats = list(dict.fromkeys(m for *_, m in slots(scene)))
    left, plans = {}, []
    for m in mats:
        try:
            convert.analyse(m)
            plans.append(m)
        except convert.Unconvertible as e:
            left[m.name] = str(e)
    s = scene.perturbed_brdf
    s.output_dir, s.pack_map, s.format = str(folder), True, "exr"
    folder.mkdir(parents=True, exist_ok=True)
    wired = lamps_of(scene)
    bakes: dict = {}
    twins: dict[str, dict[str, str]] = {}
    failed: dict[str, str] = {}
    for v in variants:
        if v["method"] == "native":
            continue
        s.method = v["method"]
        if v["method"] != "classic":
            s.layout = v.get("layout") or choice.layout_for(v["method"], v["sine_dg"])
        s.sine_g, s.sine_dg = v["sine_g"], v["sine_dg"]
        s.filtered = v.get("filtered", "none")  # each twin is its variant, not auto's choice
        made = {}
        try:
            for m in plans:
                twin, _ = convert.convert(m, s, folder, backend=BACKEND[engine], lamps=wired, scene=scene, bakes=bakes)
                twin.name = f"{m.name} [{v['name']}]"
                twin[VARIANT] = v["name"]
                made[m.name] = twin.name
        except Exception as ex:  # noqa: BLE001 - one variant's failure is a result, not the end
            failed[v["name"]] = f"{type(ex).__name__}: {ex}"
            continue
        twins[v["name"]] = made
    return {"converted": [m.name for m in plans], "left": left, "twins": twins, "failed": failed}


def show(scene, twins: dict[str, str]) -> None:
    """Every slot of the scene's meshes to the twin ``twins`` names for its original material
    (``{}``: the file's own materials, native)."""
    for ob, i, m in slots(scene):
        orig = material.original_of(m) if VARIANT in m else m
        target = twins.get(orig.name)
        ob.material_slots[i].material = bpy.data.materials[target] if target else orig


def keep_only(scene, twins: dict[str, str]) -> None:
    """Show ``twins`` and remove every other twin this module made (the tuned file's state)."""
    show(scene, twins)
    keep = set(twins.values())
    for m in [m for m in bpy.data.materials if VARIANT in m and m.name not in keep]:
        bpy.data.materials.remove(m)
    for m in bpy.data.materials:
        if VARIANT in m:
            del m[VARIANT]


def camera_object(scene, name: str | None):
    """The named camera, or the scene's own (its only one when none is active, as a glTF import
    leaves it); ``SceneFileError`` when there is none to choose."""
    if name:
        ob = bpy.data.objects.get(name)
        if ob is None or ob.type != "CAMERA":
            cams = ", ".join(sorted(o.name for o in bpy.data.objects if o.type == "CAMERA")) or "none"
            raise SceneFileError(f"no camera named {name!r} (cameras: {cams})")
        return ob
    if scene.camera is not None:
        return scene.camera
    cams = sorted((o for o in scene.objects if o.type == "CAMERA"), key=lambda o: o.name)
    if len(cams) == 1:  # a glTF import links its camera without making it the scene's
        return cams[0]
    if cams:
        raise SceneFileError(f"the scene has no active camera: give --camera NAME "
                             f"({', '.join(o.name for o in cams)})")
    raise SceneFileError("the scene has no camera: add one (or give --camera NAME)")


def prepare(scene, *, camera: str | None = None, frame: int | None = None, resolution=None,
            width: int | None = None, max_pixels: int | None = None, samples: int, threads: int,
            engine: str = "cycles") -> dict:
    """Set the scene up for the comparison's renders: the camera and frame, Cycles on the CPU
    at ``samples`` with a fixed seed, no denoising or adaptive sampling, ``resolution`` (None:
    the file's own, its percentage applied, or scaled to ``width`` when given; then scaled down,
    aspect kept, to at most ``max_pixels``), only the active view layer, linear EXR output. The
    file's lamps, world, bounces and pixel filter stay. ``engine`` "eevee": the renders are
    EEVEE's at ``samples``, with the file's own EEVEE settings (shadows, ray tracing: as saved;
    Cycles' settings are still made, for ``material_ids``). Returns what was set."""
    cam = camera_object(scene, camera)
    scene.camera = cam
    if frame is not None:
        scene.frame_set(frame)
    r = scene.render
    if resolution is None:
        pct = r.resolution_percentage / 100.0
        resolution = (max(1, round(r.resolution_x * pct)), max(1, round(r.resolution_y * pct)))
        if width:
            resolution = (width, max(8, round(width * resolution[1] / resolution[0])))
    if max_pixels and resolution[0] * resolution[1] > max_pixels:
        k = (max_pixels / (resolution[0] * resolution[1])) ** 0.5
        resolution = (max(8, int(resolution[0] * k)), max(8, int(resolution[1] * k)))
    file_engine = r.engine  # the file's, recorded: the comparison renders in ``engine``
    r.engine = "CYCLES"
    c = scene.cycles
    c.device, c.samples, c.seed = "CPU", samples, 0
    c.use_adaptive_sampling = c.use_denoising = False
    if hasattr(c, "use_animated_seed"):
        c.use_animated_seed = False
    r.resolution_x, r.resolution_y = resolution
    r.resolution_percentage = 100
    r.use_border = False
    r.threads_mode = "FIXED"
    r.threads = threads
    r.dither_intensity = 0.0
    r.use_compositing = r.use_sequencer = False
    active = bpy.context.view_layer
    for vl in scene.view_layers:
        vl.use = vl == active
    view = file_view(scene)
    eevee = _eevee(scene, samples) if engine == "eevee" else None
    scene.view_settings.view_transform = "Standard"
    s = r.image_settings
    runtime.single_layer_image(s)
    s.file_format, s.color_depth, s.exr_codec, s.color_mode = "OPEN_EXR", "32", "ZIP", "RGB"
    return {"camera": cam.name, "frame": scene.frame_current, "resolution": list(resolution), "engine": file_engine,
            "samples": samples, "view_layer": active.name, "bounces": int(c.max_bounces),
            "shading_system": "OSL" if c.shading_system else "SVM", "view": view,
            "rendered_in": engine, **({"eevee": eevee} if eevee else {})}


#: The EEVEE settings a scene file keeps (where this Blender has them), as the report names them.
EEVEE_KEPT = (("use_shadows", "shadows"), ("use_soft_shadows", "soft shadows"), ("use_raytracing", "ray tracing"),
              ("use_gtao", "ambient occlusion"), ("shadow_ray_count", "shadow rays"),
              ("shadow_step_count", "shadow steps"))


def _eevee(scene, samples: int) -> dict:
    """EEVEE for the renders at ``samples`` anti-aliasing samples, everything else as the file
    saved it; returns the kept settings (``EEVEE_KEPT``)."""
    scene.render.engine = runtime.eevee_engine()
    ee = scene.eevee
    ee.taa_render_samples = samples
    return {label: getattr(ee, prop) for prop, label in EEVEE_KEPT if hasattr(ee, prop)}


#: The colour settings that make the image a person sees of a render (curves stay as saved).
VIEW_KEYS = ("view_transform", "look", "exposure", "gamma")


def file_view(scene) -> dict:
    """How the file shows its renders: its display device and view settings (``VIEW_KEYS``)."""
    vs = scene.view_settings
    return {"display_device": scene.display_settings.display_device, **{k: getattr(vs, k) for k in VIEW_KEYS},
            "curves": bool(vs.use_curve_mapping)}


def save_display(scene, view: dict, path: Path) -> None:
    """The last render as the file shows it, by Blender's own colour management: ``view``
    (``file_view``) applied to the Render Result, saved as an 8-bit PNG. The linear settings
    the comparison renders with are restored."""
    vs, s = scene.view_settings, scene.render.image_settings
    saved = {k: getattr(vs, k) for k in VIEW_KEYS}
    fmt = (s.file_format, s.color_mode, s.color_depth)
    try:
        for k in VIEW_KEYS:  # the transform before its look: a look belongs to a transform
            setattr(vs, k, view[k])
        s.file_format, s.color_mode, s.color_depth = "PNG", "RGB", "8"
        bpy.data.images["Render Result"].save_render(filepath=str(path), scene=scene)
    finally:
        s.file_format, s.color_mode, s.color_depth = fmt
        for k in VIEW_KEYS:
            setattr(vs, k, saved[k])




def material_ids(scene, path: Path) -> dict[int, str]:
    """Render which material each pixel shows into ``path`` (``attribution.read_ids`` reads it):
    every slot of every object shows a flat emission (number, ``ID_GREEN``, ``ID_BLUE``) of its
    original material, one sample at each pixel's centre, no world. Returns number -> material
    name (the numbering covers the meshes' materials; others show as their own numbers too).
    The scene is restored."""
    c, r = scene.cycles, scene.render
    engine = r.engine  # the pass is Cycles' whatever the comparison renders in: one exact sample
    every = [(o, i, sl.material) for o in scene.objects for i, sl in enumerate(getattr(o, "material_slots", ()))
             if sl.material is not None]
    saved = (c.samples, c.filter_width, c.pixel_filter_type, c.max_bounces, r.film_transparent, scene.world,
             c.shading_system, every)
    originals = list(dict.fromkeys(material.original_of(m) if VARIANT in m else m for *_, m in every))
    numbers = {m.name: k for k, m in enumerate(originals, 1)}
    flat = {}
    for m in originals:
        f = bpy.data.materials.new(f"pb_id_{numbers[m.name]}")
        f.use_nodes = True
        tree = f.node_tree
        tree.nodes.clear()
        em = tree.nodes.new("ShaderNodeEmission")
        em.inputs["Color"].default_value = (float(numbers[m.name]), ID_GREEN, ID_BLUE, 1.0)
        out = tree.nodes.new("ShaderNodeOutputMaterial")
        tree.links.new(em.outputs[0], out.inputs["Surface"])
        flat[m.name] = f
    try:
        for ob, i, m in saved[-1]:
            orig = material.original_of(m) if VARIANT in m else m
            ob.material_slots[i].material = flat[orig.name]
        c.samples, c.filter_width, c.pixel_filter_type, c.max_bounces = 1, 0.01, "BOX", 0
        r.film_transparent, scene.world, c.shading_system = True, None, False
        r.engine = "CYCLES"
        r.filepath = str(path)
        bpy.ops.render.render(write_still=True)
    finally:
        c.samples, c.filter_width, c.pixel_filter_type, c.max_bounces, r.film_transparent, scene.world, \
            c.shading_system = saved[:-1]
        r.engine = engine
        for ob, i, m in saved[-1]:
            ob.material_slots[i].material = m
        for f in flat.values():
            bpy.data.materials.remove(f)
    return {k: name for name, k in numbers.items()}


def lamp_notes(scene, twins: dict[str, str]) -> list[dict]:
    """Per lamp: its name, type and what the converted materials model only approximately
    (``core.lamps.approximations``), read off the lamp and one twin's wiring record."""
    shadows = {}
    for name in twins.values():
        rec = json.loads(bpy.data.materials[name].get(material.RECORD, "{}"))
        for lamp in rec.get("lighting", {}).get("lamps", []):
            shadows.setdefault(lamp["name"], lamp.get("shadows", ""))
    out = []
    for ob in lamps_of(scene):
        d = ob.data
        kind = wiring.LAMP_KIND[d.type]
        notes = core_lamps.approximations(
            kind, size=float(getattr(d, "size", 0.0)),
            size_y=float(d.size_y) if kind == "area" and d.shape in ("RECTANGLE", "ELLIPSE") else None,
            radius=float(getattr(d, "shadow_soft_size", 0.0)), angle=float(getattr(d, "angle", 0.0)),
            shadows=shadows.get(ob.name, ""), node_tree=bool(getattr(d, "use_nodes", False)),
            bounces=int(scene.cycles.max_bounces))
        out.append({"name": ob.name, "type": kind, "shadows": shadows.get(ob.name, ""), "approximations": notes})
    return out

