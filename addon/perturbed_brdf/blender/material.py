"""Material builders: the shader material (OSL script node with the shader text embedded, or
the node group), the artist's material on an object, and the lamp wiring.

Selector values come from ``core.contract`` (the core's names and order).
"""
from __future__ import annotations

import dataclasses
from typing import Any

import bpy

from ..core import contract, osl_source
from . import runtime

TEXT_NAME = "perturbed_brdf.osl"


def settings_to_sockets(method: str = "exact", sine_g: str = "exact", sine_dg: str = "map",
                        layout: str = "cos_sin_tilt", perturb_diffuse: bool = True,
                        iso_sign: float = 1.0, light_type: str = "sun", **values: Any) -> dict:
    """Socket values for the shader node from core names (unknown names raise ValueError)."""
    v = contract.value
    out = {"Method": v("Method", method), "SineG": v("SineG", sine_g),
           "SineDg": v("SineDg", sine_dg), "Layout": v("Layout", layout),
           "PerturbDiffuse": int(bool(perturb_diffuse)), "IsotropicSign": float(iso_sign),
           "LightType": v("LightType", light_type)}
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


#: osl: the script node; nodes: a node group specialized for the material's choices;
#: nodes_generic: the switchable ``Perturbed BRDF`` group (every selector an input).
BACKENDS = ("osl", "nodes", "nodes_generic")


def osl_material(name: str, **kw) -> tuple[bpy.types.Material, bpy.types.Node]:
    """The material with the OSL script node (internal, the shader text embedded)."""
    return shader_material(name, backend="osl", **kw)


def shader_material(name: str, *, backend: str = "osl", offset_image=None, normal_image=None,
                    closest: bool = False, sockets: dict | None = None, links: dict | None = None,
                    uv_map: str = "", normal_node: bool = False) -> tuple[bpy.types.Material, bpy.types.Node]:
    """Image Texture(s) -> the shader node -> Emission output. ``backend``: ``osl`` (a script
    node, internal, the shader embedded), ``nodes`` (a node group built for the selector
    values in ``sockets``: only the nodes they evaluate) or ``nodes_generic`` (the
    switchable ``Perturbed BRDF`` group).

    ``sockets``: constant input values by socket name; ``links``: input name -> a callable
    ``tree -> output socket`` that makes the source node in the material's tree (or a socket).
    ``normal_node`` (``nodes``, classic): the normal map goes through Blender's own Normal Map
    node into the lighting nodes, as a hand-built node material would.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    mat, tree = new_material(name)
    if backend == "osl":
        node = runtime.script_node(tree, osl_source.shader_source(), TEXT_NAME)
    else:
        from . import node_group
        node = tree.nodes.new("ShaderNodeGroup")
        spec = node_group.Spec.from_sockets(sockets or {}) if backend == "nodes" else None
        if spec is not None and normal_node:
            spec = dataclasses.replace(spec, normal_node=True)
        node.node_tree = node_group.get(spec)
        node.name = node.label = "Perturbed BRDF"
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
    has = {s.name for s in node.inputs}  # a specialized group has only the inputs it reads
    if backend == "nodes":  # ... but a name that is no shader input at all is still an error
        from . import node_group
        unknown = (set(sockets or {}) | set(links or {})) - {n for n, *_ in node_group.INPUTS}
        if unknown:
            raise KeyError(f"no shader input named {', '.join(sorted(unknown))}")
    if "UV" in has:
        tree.links.new(coords.outputs["UV"], node.inputs["UV"])
    if "Tangent" in has:
        tree.links.new(tangent.outputs["Tangent"], node.inputs["Tangent"])
    for img, sock, alpha, y in ((offset_image, "OffsetMap", "OffsetMapAlpha", 200),
                                (normal_image, "NormalMap", None, -100)):
        if img is None or sock not in has | ({"NormalMap"} if "Normal" in has else set()):
            continue
        t = image_node(tree, img, sock, closest)
        t.location = (-600, y)
        tree.links.new(coords.outputs["UV"], t.inputs["Vector"])
        if sock == "NormalMap" and "Normal" in has:
            nm = tree.nodes.new("ShaderNodeNormalMap")
            nm.space, nm.uv_map = "TANGENT", uv_map
            nm.location = (-300, -150)
            tree.links.new(t.outputs["Color"], nm.inputs["Color"])
            tree.links.new(nm.outputs["Normal"], node.inputs["Normal"])
            continue
        tree.links.new(t.outputs["Color"], node.inputs[sock])
        if alpha and alpha in has:
            tree.links.new(t.outputs["Alpha"], node.inputs[alpha])
    for k, v in (sockets or {}).items():
        if k in has or backend != "nodes":
            set_input(node, k, v)
    for k, src in (links or {}).items():
        if k in has or backend != "nodes":
            tree.links.new(src(tree) if callable(src) else src, node.inputs[k])
    return mat, node


def set_input(node, name: str, value) -> None:
    """Set a shader-node input by name; colours take 3 values (alpha added)."""
    sock = node.inputs[name]
    if sock.type == "RGBA" and len(value) == 3:
        value = (*value, 1.0)
    sock.default_value = value


# ---------------------------------------------------------------------------------------
# The artist's material and its lamps

ROLE = "perturbed_brdf_role"  # custom property on the nodes this add-on manages
RECORD = "perturbed_brdf"  # custom property on the material: what was chosen and why
LAMP_TYPES = ("SUN", "POINT")


def build_for_object(obj, settings, *, sine_g: str, sine_dg: str, layout: str | None,
                     record: dict, name: str | None = None,
                     backend: str = "osl") -> tuple[bpy.types.Material, bpy.types.Node]:
    """The material (OSL or node group) on ``obj``'s active slot (appended when it has none)."""
    import json
    classic = settings.method == "classic"
    # "": the UV map Blender renders with (the render-active one), for the image, the tangent
    # and the node group's own Normal Map node alike; a name would break when it is renamed
    uv_map = ""
    record = dict(record, uv_map=next((u.name for u in obj.data.uv_layers if u.active_render), ""))
    sockets = settings_to_sockets(
        settings.method, sine_g, sine_dg, layout=layout if layout and not classic else "cos_sin_tilt",
        Exponent=float(settings.exponent), Ambient=float(settings.ambient),
        DiffuseColor=tuple(settings.diffuse_color), SpecularColor=tuple(settings.specular_color),
        LightVector=(0.3, -0.4, 0.866))
    kw = {"normal_image": settings.normal_image} if classic else {"offset_image": settings.map_image}
    mat, node = shader_material(name or f"Perturbed BRDF {obj.name}", backend=backend, uv_map=uv_map,
                                sockets=sockets, **kw)
    node[ROLE] = "lamp"
    mat[RECORD] = json.dumps(record)
    if obj.material_slots:
        obj.material_slots[obj.active_material_index].material = mat
    else:
        obj.data.materials.append(mat)
    return mat, node


def managed(tree, role: str) -> list:
    return [n for n in tree.nodes if n.get(ROLE) == role]


def _drive(sock, index, target_id, id_type: str, path: str, expression: str | None = None) -> None:
    fc = sock.driver_add("default_value", index) if index is not None else sock.driver_add("default_value")
    d = fc.driver
    d.type = "SCRIPTED" if expression else "AVERAGE"
    while d.variables:
        d.variables.remove(d.variables[0])
    v = d.variables.new()
    v.name = "var"
    v.type = "SINGLE_PROP"
    v.targets[0].id_type = id_type
    v.targets[0].id = target_id
    v.targets[0].data_path = path
    if expression:
        d.expression = expression  # a simple expression: evaluated without Python


def _clear_drivers(tree, node) -> None:
    ad = tree.animation_data
    if not ad:
        return
    prefix = f'nodes["{node.name}"]'
    for fc in [f for f in ad.drivers if f.data_path.startswith(prefix)]:
        ad.drivers.remove(fc)


def _copy_inputs(src, dst) -> None:
    """Links and values of ``src``'s inputs onto ``dst``'s inputs of the same name."""
    tree = src.id_data
    to = {s.name: s for s in dst.inputs}
    for s in src.inputs:
        if s.name not in to:
            continue
        if s.is_linked:
            tree.links.new(s.links[0].from_socket, to[s.name])
        elif hasattr(s, "default_value"):
            to[s.name].default_value = s.default_value


def wire_lights(mat: bpy.types.Material, lamps: list) -> list[str]:
    """One script node per lamp, driven by the lamp, summed into the output. Idempotent:
    the nodes and drivers of a previous run are replaced. Returns the lamps wired."""
    tree = mat.node_tree
    nodes = managed(tree, "lamp")
    if not nodes:
        raise ValueError(f"material {mat.name!r} was not built by Perturbed BRDF (no shader node of its own)")
    base = min(nodes, key=lambda n: n.get("perturbed_brdf_lamp_index", 0))
    for n in nodes:
        _clear_drivers(tree, n)
        if n is not base:
            tree.nodes.remove(n)
    for n in managed(tree, "sum"):
        tree.nodes.remove(n)
    out = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    emissions = []
    from . import node_group
    for i, lamp in enumerate(lamps):
        point = lamp.data.type == "POINT"
        light_type = "point" if point else "sun"
        if i == 0:
            node = base
        else:
            if base.bl_idname == "ShaderNodeGroup":
                node = tree.nodes.new("ShaderNodeGroup")
                node.node_tree = base.node_tree
            else:
                node = tree.nodes.new("ShaderNodeScript")
                node.mode, node.script = "INTERNAL", base.script
                runtime.update_script(node)
            _copy_inputs(base, node)
            node.inputs["Ambient"].default_value = 0.0  # the ambient term is added once
            node.location = (base.location[0], base.location[1] - 520 * i)
        spec = node_group.spec_of(node.node_tree) if node.bl_idname == "ShaderNodeGroup" else None
        if spec is not None and spec.light_type != light_type:
            # a specialized group is built for one lamp type: this lamp's twin, wiring kept
            twin = tree.nodes.new("ShaderNodeGroup")
            twin.node_tree = node_group.get(dataclasses.replace(spec, light_type=light_type))
            twin.location = node.location
            _copy_inputs(node, twin)
            if node is base:
                base = twin
            tree.nodes.remove(node)
            node = twin
        node[ROLE] = "lamp"
        node["perturbed_brdf_lamp_index"] = i
        node["perturbed_brdf_lamp"] = lamp.name
        node.label = f"Perturbed BRDF: {lamp.name}"
        if "LightType" in node.inputs:
            node.inputs["LightType"].default_value = contract.value("LightType", light_type)
        col = 3 if point else 2  # position, or the lamp's +z (towards the lamp) for a sun
        for k in range(3):
            # RNA stores matrices column-major: the path [c][r] is Python's m[r][c]
            _drive(node.inputs["LightVector"], k, lamp, "OBJECT", f"matrix_world[{col}][{k}]")
            _drive(node.inputs["LightColor"], k, lamp.data, "LIGHT", f"color[{k}]")
        # Sun: irradiance in W/m^2; point lamp: intensity (power / 4 pi), no distance falloff.
        _drive(node.inputs["Strength"], None, lamp.data, "LIGHT", "energy",
               "var / (4 * pi)" if point else None)
        emissions.append(node.outputs["Emission"])
    acc = emissions[0]
    for i, e in enumerate(emissions[1:], 1):
        add = tree.nodes.new("ShaderNodeAddShader")
        add[ROLE] = "sum"
        add.location = (out.location[0] - 150, out.location[1] - 200 * i)
        tree.links.new(acc, add.inputs[0])
        tree.links.new(e, add.inputs[1])
        acc = add.outputs[0]
    tree.links.new(acc, out.inputs["Surface"])
    return [lamp.name for lamp in lamps]
