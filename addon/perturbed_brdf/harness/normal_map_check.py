"""The classic mode against Blender's own Normal Map node, on curved and mirrored-UV meshes.

Both read the *same* Image Texture node, so they get identical colours; each shading normal
is rendered as an emission colour ``(n + 1) / 2`` and the angle between them is measured per
pixel. Blender's node uses the mesh's MikkTSpace tangent and its sign attribute; the script
node gets the tangent from a Tangent node (which carries no sign) and derives the sign from
the UV's screen derivatives (``TangentSign = 0``).
"""
from __future__ import annotations

import math

import bpy
import numpy as np

from ..core import bake
from ..blender import material
from . import scene as sc

SIZE = (160, 160)  # render resolution
MESHES = ("uv_sphere", "mirrored_uv")


def _normal_image() -> bpy.types.Image:
    """A bumpy normal map (OpenGL) from an analytic height field, 256 x 128, float."""
    h, w = 128, 256
    y, x = np.mgrid[0:h, 0:w] / np.array([h, w])[:, None, None]
    height = 0.5 + 0.25 * np.sin(2 * np.pi * 6 * x) * np.cos(2 * np.pi * 3 * y) + 0.15 * np.sin(2 * np.pi * 17 * (x + y))
    n = bake.normals_from_height(height.astype(np.float32), strength=12.0)
    return sc.float_image("pb_nm", (n + 1) / 2)


def _encode(tree, socket):
    """(n + 1) / 2 as an emission colour."""
    vm = tree.nodes.new("ShaderNodeVectorMath")
    vm.operation = "MULTIPLY_ADD"
    vm.inputs[1].default_value = (0.5, 0.5, 0.5)
    vm.inputs[2].default_value = (0.5, 0.5, 0.5)
    tree.links.new(socket, vm.inputs[0])
    em = tree.nodes.new("ShaderNodeEmission")
    tree.links.new(vm.outputs["Vector"], em.inputs["Color"])
    return em.outputs["Emission"]


def _material(image, uv_map: str, tangent_sign: float):
    mat, node = material.osl_material("pb_nm_check", normal_image=image, uv_map=uv_map,
                                      sockets=material.settings_to_sockets("classic", TangentSign=tangent_sign))
    tree = mat.node_tree
    tex = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeTexImage")
    nm = tree.nodes.new("ShaderNodeNormalMap")
    nm.space = "TANGENT"
    nm.uv_map = uv_map
    tree.links.new(tex.outputs["Color"], nm.inputs["Color"])
    out = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    return mat, tree, out, _encode(tree, node.outputs["ShadingNormal"]), _encode(tree, nm.outputs["Normal"])


def _mesh(kind: str) -> bpy.types.Object:
    if kind not in MESHES:
        raise ValueError(f"unknown mesh {kind!r}; choose one of {', '.join(MESHES)}")
    if kind == "uv_sphere":
        bpy.ops.mesh.primitive_uv_sphere_add(segments=64, ring_count=32, radius=1.0)
        ob = bpy.context.active_object
        bpy.ops.object.shade_smooth()
        return ob
    # A gently curved grid whose left half's UVs are mirrored (u -> 1 - u): tangent sign -1.
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=24, y_subdivisions=24, size=2.0)
    ob = bpy.context.active_object
    me = ob.data
    for v in me.vertices:
        v.co.z = 0.15 * math.cos(1.3 * v.co.x) * math.cos(1.1 * v.co.y)
    uv = me.uv_layers.active or me.uv_layers.new(name="UVMap")
    for poly in me.polygons:
        cx = sum(me.vertices[me.loops[li].vertex_index].co.x for li in poly.loop_indices) / poly.loop_total
        for li in poly.loop_indices:
            co = me.vertices[me.loops[li].vertex_index].co
            u, v = (co.x + 1) / 2, (co.y + 1) / 2
            uv.data[li].uv = (1 - u if cx < 0 else u, v)
    ob.rotation_euler = (math.radians(-35), 0, 0)
    bpy.ops.object.shade_smooth()
    return ob


def compare(kind: str, tangent_sign: float = 0.0) -> dict:
    """Angle statistics (degrees) between our classic normal and Blender's Normal Map node.

    ``tangent_sign`` is the script node's TangentSign: 0 derives it (the default); +1 shows
    what a fixed sign costs on mirrored UVs."""
    scene = sc.reset()
    sc.cycles_settings(scene, osl=True, width=SIZE[0], height=SIZE[1])
    ob = _mesh(kind)
    uv_map = ob.data.uv_layers.active.name
    img = _normal_image()
    mat, tree, out, ours, blenders = _material(img, uv_map, tangent_sign)
    ob.data.materials.clear()
    ob.data.materials.append(mat)
    cam = bpy.data.cameras.new("Camera")
    cam_ob = bpy.data.objects.new("Camera", cam)
    scene.collection.objects.link(cam_ob)
    cam_ob.location = (0, -4.2, 0.6) if kind == "uv_sphere" else (0, -0.4, 3.6)
    cam_ob.rotation_euler = (math.radians(82), 0, 0) if kind == "uv_sphere" else (math.radians(6), 0, 0)
    scene.camera = cam_ob
    renders = {}
    for name, sock in (("ours", ours), ("blender", blenders)):
        tree.links.new(sock, out.inputs["Surface"])
        renders[name] = sc.render(scene)
    a, b = (2 * renders[k] - 1 for k in ("ours", "blender"))
    # Background is black; an encoded unit normal never is (its channels sum to >= 0.6).
    mask = (renders["ours"].sum(-1) > 0.1) & (renders["blender"].sum(-1) > 0.1)
    a = a[mask] / np.linalg.norm(a[mask], axis=-1, keepdims=True)
    b = b[mask] / np.linalg.norm(b[mask], axis=-1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip(np.sum(a * b, -1), -1, 1)))
    return {"mesh": kind, "tangent_sign": tangent_sign, "pixels": int(mask.sum()), "max_deg": float(ang.max()),
            "p99_deg": float(np.percentile(ang, 99)), "p50_deg": float(np.median(ang)),
            "share_over_0.5_deg": float(np.mean(ang > 0.5))}
