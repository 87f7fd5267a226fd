"""Build a comparison scene (``core.scenes.SceneSpec``) through the add-on's own operators:
Bake Offset Map (once per layout a method needs), Create Material, Wire Lights.

A variant is (method, sine for sin g, sine for sin dg, layout); each gets its own material on
the same object, so switching variants is switching the object's material.
"""
from __future__ import annotations

import math
from pathlib import Path

import bpy

from ..core import choice, imageio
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
          threads: int, map_size: int | None = None) -> dict:
    """The scene with its maps baked by the add-on; returns handles for ``add_variant``."""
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
    # texture system, which mip-maps them by ray differentials (filtering encoded offsets
    # differently from normals). Packed is also the add-on's default.
    st.output_dir, st.format, st.pack_map = str(work), "exr", True
    maps = {}
    for layout in sorted(set(choice.LAYOUT_FOR.values()) | {choice.STORED_SIN_LAYOUT, "cos_dxdy"}):
        st.layout = layout
        _run(bpy.ops.perturbed_brdf.bake_offset_map)
        maps[layout] = st.map_image
    if kind == "normal":  # the user's own normal map is the classic reference's
        from ..blender import baking
        st.normal_image = baking.load_map(source, True)
    normal = st.normal_image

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
    return {"scene": scene, "object": ob, "maps": maps, "normal": normal, "lamp": lamp_ob, "spec": spec}


def _run(op, **kw) -> None:
    r = op(**kw)
    if r != {"FINISHED"}:
        raise RuntimeError(f"{op.idname()} returned {r}")


def add_variant(h: dict, name: str, method: str, sine_g: str, sine_dg: str, exponent: float,
                layout: str | None = None) -> bpy.types.Material:
    """A material for one variant, built by Create Material + Wire Lights; ``layout`` the map's
    (default: the least the variant needs, ``choice.layout_for``)."""
    scene, ob, spec = h["scene"], h["object"], h["spec"]
    st = scene.perturbed_brdf
    layout = layout or choice.layout_for(method, sine_dg)
    st.map_image = h["maps"][layout] if layout else None
    st.normal_image = h["normal"]
    st.method, st.sine_g, st.sine_dg, st.exponent = method, sine_g, sine_dg, exponent
    st.diffuse_color, st.specular_color, st.ambient = spec.diffuse, spec.specular, spec.ambient
    # the paper's model, measured as the paper states it: its falloff-free lamp and a constant
    # ambient (the world is black here only to keep the native setup's bounces out)
    st.radiometry, st.world_ambient = "paper", False
    st.backend = "osl"
    _run(bpy.ops.perturbed_brdf.create_material, object_name=ob.name)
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


def use(h: dict, mat: bpy.types.Material, native: bool = False) -> None:
    """Show ``mat`` on the object; the native setup needs a bounce for its direct light."""
    ob = h["object"]
    ob.data.materials.clear()
    ob.data.materials.append(mat)
    h["scene"].cycles.max_bounces = 1 if native else 0
    h["scene"].cycles.shading_system = not native
