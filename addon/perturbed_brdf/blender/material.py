"""Material builders: the OSL script-node material (self-contained: the shader text embedded).

Selector values come from ``core.osl_source.selector_values`` (the core's names and order).
"""
from __future__ import annotations

from typing import Any

import bpy

from ..core import osl_source
from . import runtime

TEXT_NAME = "perturbed_brdf.osl"


def settings_to_sockets(method: str = "exact", sine_g: str = "exact", sine_dg: str = "map",
                        layout: str = "cos_sin_tilt", perturb_diffuse: bool = True,
                        iso_sign: float = 1.0, light_type: str = "sun", **values: Any) -> dict:
    """Socket values for the script node from core names (unknown names raise ValueError)."""
    sel = osl_source.selector_values()

    def pick(sock, name):
        try:
            return sel[sock][name]
        except KeyError:
            raise ValueError(f"unknown {sock} {name!r}; choose one of {', '.join(sel[sock])}") from None
    out = {"Method": pick("Method", method), "SineG": pick("SineG", sine_g),
           "SineDg": pick("SineDg", sine_dg), "Layout": pick("Layout", layout),
           "PerturbDiffuse": int(bool(perturb_diffuse)), "IsotropicSign": float(iso_sign),
           "LightType": pick("LightType", light_type)}
    out.update(values)
    return out


def image_node(tree, image: bpy.types.Image, label: str, closest: bool = False):
    n = tree.nodes.new("ShaderNodeTexImage")
    n.image = image
    n.label = label
    n.interpolation = "Closest" if closest else "Linear"
    n.extension = "REPEAT"
    return n


def new_material(name: str) -> tuple[bpy.types.Material, bpy.types.NodeTree]:
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:  # Blender < 5 needs use_nodes
        mat.use_nodes = True
    tree = mat.node_tree
    tree.nodes.clear()
    return mat, tree


def osl_material(name: str, *, offset_image=None, normal_image=None, closest: bool = False,
                 sockets: dict | None = None, links: dict | None = None,
                 uv_map: str = "") -> tuple[bpy.types.Material, bpy.types.Node]:
    """Image Texture(s) -> script node (internal, shader embedded) -> Emission output.

    ``sockets``: constant input values by socket name; ``links``: input name -> output socket
    of another node in the same tree (create those with ``tree = mat.node_tree`` afterwards
    via the returned node's ``id_data``), or a callable ``tree -> socket``.
    """
    mat, tree = new_material(name)
    node = runtime.script_node(tree, osl_source.shader_source(), TEXT_NAME)
    node.location = (0, 0)
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    out.location = (300, 0)
    tree.links.new(node.outputs["Emission"], out.inputs["Surface"])
    coords = tree.nodes.new("ShaderNodeUVMap")
    coords.uv_map = uv_map
    coords.location = (-900, 0)
    tangent = tree.nodes.new("ShaderNodeTangent")
    tangent.direction_type = "UV_MAP"
    tangent.uv_map = uv_map
    tangent.location = (-300, -400)
    tree.links.new(coords.outputs["UV"], node.inputs["UV"])
    tree.links.new(tangent.outputs["Tangent"], node.inputs["Tangent"])
    for img, sock, alpha, y in ((offset_image, "OffsetMap", "OffsetMapAlpha", 200),
                                (normal_image, "NormalMap", None, -100)):
        if img is None:
            continue
        t = image_node(tree, img, sock, closest)
        t.location = (-600, y)
        tree.links.new(coords.outputs["UV"], t.inputs["Vector"])
        tree.links.new(t.outputs["Color"], node.inputs[sock])
        if alpha:
            tree.links.new(t.outputs["Alpha"], node.inputs[alpha])
    for k, v in (sockets or {}).items():
        set_input(node, k, v)
    for k, src in (links or {}).items():
        tree.links.new(src(tree) if callable(src) else src, node.inputs[k])
    return mat, node


def set_input(node, name: str, value) -> None:
    """Set a script-node input by name; colours take 3 values (alpha added)."""
    sock = node.inputs[name]
    if sock.type == "RGBA" and len(value) == 3:
        value = (*value, 1.0)
    sock.default_value = value
