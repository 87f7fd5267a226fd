"""Build a comparison scene (``core.scenes.SceneSpec``) through the add-on's own operators:
Bake Offset Map (once per layout a method needs), Create Material, Wire Lights.

A variant is (method, sine for sin g, sine for sin dg, layout); each gets its own material on
the same object, so switching variants is switching the object's material.
"""
from __future__ import annotations

import math
from pathlib import Path

import bpy

from ..core import bake, choice, imageio
from . import scene as sc, scenes


def _ensure_registered() -> None:
    if not hasattr(bpy.types.Scene, "perturbed_brdf"):
        from ..blender import addon
        addon.register()


def _disk(radius: float = 1.0, segments: int = 160) -> bpy.types.Object:
    verts = [(0.0, 0.0, 0.0)] + [(radius * math.cos(2 * math.pi * i / segments),
                                  radius * math.sin(2 * math.pi * i / segments), 0.0) for i in range(segments)]
    faces = [(0, 1 + i, 1 + (i + 1) % segments) for i in range(segments)]
    me = bpy.data.meshes.new("Disk")
    me.from_pydata(verts, [], faces)
    uv = me.uv_layers.new(name="UVMap")
    for poly in me.polygons:
        for li in poly.loop_indices:
            co = me.vertices[me.loops[li].vertex_index].co
            uv.data[li].uv = ((co.x / radius + 1) / 2, (co.y / radius + 1) / 2)
    ob = bpy.data.objects.new("Disk", me)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def _mesh(spec: scenes.SceneSpec) -> bpy.types.Object:
    if spec.mesh == "disk":
        return _disk()
    if spec.mesh == "uv_sphere":
        bpy.ops.mesh.primitive_uv_sphere_add(segments=96, ring_count=48, radius=1.0)
        ob = bpy.context.active_object
        bpy.ops.object.shade_smooth()
        return ob
    if spec.mesh == "plane":
        bpy.ops.mesh.primitive_plane_add(size=4.0)
        ob = bpy.context.active_object
        for d in ob.data.uv_layers.active.data:
            d.uv = (d.uv[0] * spec.uv_repeat, d.uv[1] * spec.uv_repeat)
        return ob
    raise ValueError(f"unknown mesh {spec.mesh!r}")


def build(spec: scenes.SceneSpec, work: Path, *, resolution: tuple[int, int], samples: int,
          threads: int, map_size: int | None = None, pack: bool = True) -> dict:
    """The scene with its maps baked by the add-on; returns handles for ``add_variant``.
    ``pack``: pack the maps (Cycles reads them texel by texel); else they stay files, which an
    OSL shader reads through OpenImageIO's texture system, mip-mapped by ray differentials. The
    handles' ``normal_packed`` is the normal map packed either way (the truth's, ``add_truth``)."""
    _ensure_registered()
    scene = sc.reset()
    scene.render.engine = "CYCLES"
    c = scene.cycles
    c.device, c.shading_system, c.samples = "CPU", True, samples
    c.use_denoising = c.use_adaptive_sampling = False
    c.max_bounces = 0
    c.seed = 0
    scene.render.resolution_x, scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    scene.render.threads_mode = "FIXED"
    scene.render.threads = threads
    scene.view_settings.view_transform = "Standard"
    s = scene.render.image_settings
    s.file_format, s.color_depth, s.exr_codec, s.color_mode = "OPEN_EXR", "32", "ZIP", "RGB"

    work.mkdir(parents=True, exist_ok=True)
    size = map_size or spec.map_size
    if spec.source_file:
        source, kind = Path(spec.source_file), spec.source_kind
    else:
        source, kind = work / f"{spec.name}_height.exr", "height"
        imageio.write_image(source, spec.height(size))
    ob = _mesh(spec)
    st = scene.perturbed_brdf
    st.source_kind, st.filepath, st.source, st.strength = "FILE", str(source), kind, spec.strength
    # Packed maps go through Cycles' own image manager; file images in OSL go through OIIO's
    # texture system, which mip-maps them by ray differentials. Packed is the add-on's default.
    st.output_dir, st.format, st.pack_map = str(work), "exr", pack
    maps = {}
    for layout in sorted(set(choice.LAYOUT_FOR.values()) | {choice.STORED_SIN_LAYOUT, "cos_dxdy"}):
        st.layout = layout
        _run(bpy.ops.perturbed_brdf.bake_offset_map)
        maps[layout] = st.map_image
    if kind == "normal":  # the user's own normal map is the classic reference's
        from ..blender import baking
        st.normal_image = baking.load_map(source, True, bake.NORMAL_LAYOUT)
    normal = st.normal_image
    maps[bake.NORMAL_LAYOUT] = normal  # the normal layout's offset map is classic's image itself
    normal_packed = normal
    if normal.packed_file is None:  # the truth reads the map unfiltered: a packed copy
        normal_packed = normal.copy()
        normal_packed.pack()

    lamp = bpy.data.lights.new("Lamp", spec.lamp.kind)
    lamp.energy, lamp.color = spec.lamp.energy, spec.lamp.color
    lamp_ob = bpy.data.objects.new("Lamp", lamp)
    scene.collection.objects.link(lamp_ob)
    lamp_ob.rotation_euler = tuple(math.radians(a) for a in spec.lamp.rotation_deg)
    lamp_ob.location = spec.lamp.location
    cam = bpy.data.cameras.new("Camera")
    cam.lens = spec.lens_mm
    cam_ob = bpy.data.objects.new("Camera", cam)
    scene.collection.objects.link(cam_ob)
    cam_ob.location = spec.camera_location
    cam_ob.rotation_euler = tuple(math.radians(a) for a in spec.camera_rotation_deg)
    scene.camera = cam_ob
    world = bpy.data.worlds.new("Black")
    world.color = (0, 0, 0)
    if world.node_tree is not None:  # new worlds render their Background node (grey by default)
        for n in world.node_tree.nodes:
            if n.bl_idname == "ShaderNodeBackground":
                n.inputs["Color"].default_value = (0, 0, 0, 1)
    scene.world = world
    return {"scene": scene, "object": ob, "maps": maps, "normal": normal, "normal_packed": normal_packed,
            "lamp": lamp_ob, "spec": spec}


def _run(op, **kw) -> None:
    r = op(**kw)
    if r != {"FINISHED"}:
        raise RuntimeError(f"{op.idname()} returned {r}")


def add_variant(h: dict, name: str, method: str, sine_g: str, sine_dg: str, exponent: float,
                layout: str | None = None, *, backend: str = "osl", filtered: str = "none",
                normal: bpy.types.Image | None = None) -> bpy.types.Material:
    """A material for one variant, built by Create Material + Wire Lights; ``layout`` the map's
    (default: the least the variant needs, ``choice.layout_for``); ``backend`` osl or nodes;
    ``filtered`` what it knows of a filtered map; ``normal`` another normal image for classic."""
    scene, ob, spec = h["scene"], h["object"], h["spec"]
    st = scene.perturbed_brdf
    layout = layout or choice.layout_for(method, sine_dg)
    st.map_image = h["maps"][layout] if layout else None
    st.normal_image = normal or h["normal"]
    st.filtered = filtered
    st.method, st.sine_g, st.sine_dg, st.exponent = method, sine_g, sine_dg, exponent
    st.diffuse_color, st.specular_color, st.ambient = spec.diffuse, spec.specular, spec.ambient
    # the paper's model, measured as the paper states it: its falloff-free lamp and a constant
    # ambient (the world is black here only to keep the native setup's bounces out)
    st.radiometry, st.world_ambient = "paper", False
    st.backend = backend
    engine = scene.render.engine  # Create Material switches the scene to Cycles for OSL
    _run(bpy.ops.perturbed_brdf.create_material, object_name=ob.name)
    scene.render.engine = engine
    _run(bpy.ops.perturbed_brdf.wire_lights, object_name=ob.name, lights=h["lamp"].name)
    mat = ob.active_material
    mat.name = name
    mat.use_fake_user = True  # the next variant's Create Material replaces it in the slot: kept
    return mat


def add_native(h: dict, name: str, exponent: float) -> bpy.types.Material:
    """Blender's own setup for context: Principled BSDF + Normal Map node, the real lamp.

    Roughness from the Blinn-Phong exponent by the usual equivalence alpha = sqrt(2 / (n + 2))."""
    from ..blender import material
    spec = h["spec"]
    mat, tree = material.new_material(name)
    bsdf = tree.nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.inputs["Base Color"].default_value = (*spec.diffuse, 1.0)
    bsdf.inputs["Roughness"].default_value = math.sqrt(math.sqrt(2.0 / (exponent + 2.0)))
    tex = material.image_node(tree, h["normal"], "Normal map")
    nm = tree.nodes.new("ShaderNodeNormalMap")
    tree.links.new(tex.outputs["Color"], nm.inputs["Color"])
    tree.links.new(nm.outputs["Normal"], bsdf.inputs["Normal"])
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    return mat


def use(h: dict, mat: bpy.types.Material, native: bool = False, engine: str = "cycles",
        shadows: bool = True) -> None:
    """Show ``mat`` on the object in ``engine`` (cycles: OSL; svm: Cycles' SVM; eevee: its node
    material as it is, EEVEE's ``shadows`` on or off); the native setup needs a bounce for its
    direct light in Cycles."""
    from . import scenes
    ob = h["object"]
    ob.data.materials.clear()
    ob.data.materials.append(mat)
    scene = h["scene"]
    scene.cycles.max_bounces = 1 if native else 0
    scene.cycles.shading_system = scenes.osl_rows(engine) and not native
    set_engine(scene, engine, scene.cycles.samples, shadows)


def cast_shadows(h: dict, engine: str, shadows: bool) -> None:
    """Without ``shadows`` in Cycles SVM the scene's lamp casts none (before the materials are
    wired), so the node materials keep their emission surface; EEVEE turns its shadow maps off
    instead (``set_engine``), and Cycles' OSL traces its own."""
    if engine == "svm":
        h["lamp"].data.use_shadow = shadows


def set_engine(scene, engine: str, samples: int, shadows: bool = True) -> None:
    """Render with ``engine`` at ``samples`` per pixel (Cycles keeps its samples in
    ``scene.cycles``; EEVEE in ``runtime.eevee_render``'s settings, its ``shadows`` on where
    asked and something in the scene can cast one: a lone flat object cannot, and under
    software GL shadow maps cost seconds a frame)."""
    from ..blender import runtime, wiring
    if engine == "eevee":
        scene.render.engine = runtime.eevee_engine()
        runtime.eevee_render(scene, samples, shadows and wiring.has_shadow_casters(scene))
    else:
        scene.render.engine = "CYCLES"
        scene.cycles.samples = samples


def add_truth(h: dict, exponent: float) -> bpy.types.Material:
    """The truth's material: classic normal mapping (OSL) on the packed normal map, which
    Cycles reads texel by texel; rendered with many samples, the pixel filter integrates the
    shading over each pixel's footprint (``render_truth``)."""
    return add_variant(h, f"{exponent:g}/truth", "classic", "exact", "exact", exponent, backend="osl",
                       normal=h["normal_packed"])


def render_truth(h: dict, mat: bpy.types.Material, renders, samples: int) -> None:
    """``mat`` in Cycles at ``samples`` per pixel, once per ``(seed, path)`` of ``renders``:
    two seeds' agreement is the truth's own noise. The scene's engine and samples are restored."""
    scene = h["scene"]
    engine, before, seed, device = scene.render.engine, scene.cycles.samples, scene.cycles.seed, scene.cycles.device
    try:
        use(h, mat, False, "cycles")
        scene.cycles.device = "CPU"  # the truth is OSL on the CPU, wherever the rows render
        scene.cycles.samples = samples
        for s, path in renders:
            scene.cycles.seed = s
            scene.render.filepath = str(path)
            bpy.ops.render.render(write_still=True)
    finally:
        scene.cycles.samples, scene.cycles.seed, scene.cycles.device = before, seed, device
        scene.render.engine = engine
