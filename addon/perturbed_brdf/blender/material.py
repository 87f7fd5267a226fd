"""Material builders: the shader material (OSL script node with the shader text embedded, or
the node group) and the artist's material on an object; the lamps are wired by ``wiring``.

Selector values come from ``core.contract`` (the core's names and order).
"""
from __future__ import annotations

import dataclasses
import json
from typing import Any

import bpy

from ..core import contract, osl_source
from . import runtime

TEXT_NAME = "perturbed_brdf.osl"


def settings_to_sockets(method: str = "exact", sine_g: str = "exact", sine_dg: str = "map",
                        layout: str = "cos_sin_tilt", perturb_diffuse: bool = True,
                        iso_sign: float = 1.0, light_type: str = "sun", radiometry: str = "blender",
                        bump_correction: str | None = None, filtered: str = "none", **values: Any) -> dict:
    """Socket values for the shader node from core names (unknown names raise ValueError);
    ``bump_correction`` None: this Blender's (``runtime.bump_correction``); ``filtered``: what
    the method knows of a filtered map (``brdf.FILTERED``)."""
    v = contract.value
    out = {"Method": v("Method", method), "SineG": v("SineG", sine_g),
           "SineDg": v("SineDg", sine_dg), "Layout": v("Layout", layout),
           "PerturbDiffuse": int(bool(perturb_diffuse)), "IsotropicSign": float(iso_sign),
           "LightType": v("LightType", light_type), "Radiometry": v("Radiometry", radiometry),
           "BumpCorrection": v("BumpCorrection", bump_correction or runtime.bump_correction()),
           "Filtered": v("Filtered", filtered)}
    out.update(values)
    return out


def uneven_scale(objects) -> bool:
    """Whether any of ``objects`` is scaled unevenly (its world matrix is no rotation times one
    scale): then Blender's Normal Map node's object-space frame differs from a world one, and
    the material needs the shader's ObjectScale."""
    for ob in objects:
        m = ob.matrix_world.to_3x3()
        g = m.transposed() @ m  # s^2 I for a rotation times a uniform scale
        tr = (g[0][0] + g[1][1] + g[2][2]) / 3.0
        if any(abs(g[i][j] - (tr if i == j else 0.0)) > 1e-5 * tr for i in range(3) for j in range(3)):
            return True
    return False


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
                    uv_map: str = "", normal_node: bool = False,
                    into: bpy.types.Material | None = None) -> tuple[bpy.types.Material, bpy.types.Node]:
    """Image Texture(s) -> the shader node -> Emission output. ``backend``: ``osl`` (a script
    node, internal, the shader embedded), ``nodes`` (a node group built for the selector
    values in ``sockets``: only the nodes they evaluate) or ``nodes_generic`` (the
    switchable ``Perturbed BRDF`` group).

    ``sockets``: constant input values by socket name; ``links``: input name -> a callable
    ``tree -> output socket`` that makes the source node in the material's tree (or a socket).
    ``normal_node`` (``nodes``, classic): the normal map goes through Blender's own Normal Map
    node into the lighting nodes, as a hand-built node material would. ``into``: build into
    this material's tree (which has no Material Output left) instead of a new material.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    mat, tree = (into, into.node_tree) if into is not None else new_material(name)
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
    if backend == "osl" and (sockets or {}).get("ObjectScale"):
        # an unevenly scaled object: the frame Blender's Normal Map node applies the map in
        from .node_expr import E
        from .node_lamps import object_scale_frame
        e = E(tree)
        e.stage("The frame of an unevenly scaled object (Blender's Normal Map node)")
        t_frame, b_frame, n_frame = object_scale_frame(e, uv_map)
        e.frame.location = (-1400, -700)  # beside the shader; the artist's nodes stay where they are
        tree.links.new(t_frame, node.inputs["Tangent"])
        tree.links.new(b_frame, node.inputs["Bitangent"])
        tree.links.new(n_frame, node.inputs["FrameNormal"])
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


def build_for_object(obj, settings, *, sine_g: str, sine_dg: str, layout: str | None,
                     record: dict, name: str | None = None,
                     backend: str = "osl", filtered: str = "none") -> tuple[bpy.types.Material, bpy.types.Node, str]:
    """The material (OSL or node group) on ``obj``'s active slot (appended when it has none);
    the material it replaces is kept (``keep_replaced``, whose line is returned third)."""
    classic = settings.method == "classic"
    # "": the UV map Blender renders with (the render-active one), for the image, the tangent
    # and the node group's own Normal Map node alike; a name would break when it is renamed
    uv_map = ""
    radiometry = getattr(settings, "radiometry", contract.DEFAULTS["Radiometry"])
    record = dict(record, uv_map=next((u.name for u in obj.data.uv_layers if u.active_render), ""),
                  ambient=float(settings.ambient), radiometry=radiometry,
                  bump_correction=runtime.bump_correction())
    sockets = settings_to_sockets(
        settings.method, sine_g, sine_dg, layout=layout if layout and not classic else "cos_sin_tilt",
        radiometry=radiometry, filtered=filtered,
        Exponent=float(settings.exponent), Ambient=float(settings.ambient),
        DiffuseColor=tuple(settings.diffuse_color), SpecularColor=tuple(settings.specular_color),
        LightVector=(0.3, -0.4, 0.866), ObjectScale=int(uneven_scale([obj])))
    record["object_scale"] = bool(sockets["ObjectScale"])
    kw = {"normal_image": settings.normal_image} if classic else {"offset_image": settings.map_image}
    mat, node = shader_material(name or f"Perturbed BRDF {obj.name}", backend=backend, uv_map=uv_map,
                                sockets=sockets, **kw)
    node[ROLE] = "lamp"
    mat[RECORD] = json.dumps(record)
    mat[BUILT_ON] = obj  # Use Perturbed puts it back on this object only
    if obj.material_slots:
        slot = obj.material_slots[obj.active_material_index]
        old = slot.material
        slot.material = mat
        return mat, node, keep_replaced(old, mat)
    obj.data.materials.append(mat)
    return mat, node, ""


#: ID property on a Perturbed BRDF material: the artist's material it stands in for (an ID
#: reference, so it follows renames and holds a user of its own).
ORIGINAL = "perturbed_brdf_original"
#: ID property on a material Create Material built: the object it was built for.
BUILT_ON = "perturbed_brdf_built_on"


def original_of(mat):
    """The artist's material ``mat`` replaced (None when it replaced none)."""
    found = mat.get(ORIGINAL) if mat is not None else None
    return found if isinstance(found, bpy.types.Material) else None


def keep_replaced(old, new) -> str:
    """Keep the material ``new`` took the place of, so that saving never drops it: the artist's
    material gets a fake user and ``new`` refers to it (``ORIGINAL``); an earlier Perturbed BRDF
    material passes its original on and is removed when nothing else uses it (``new`` is its
    rebuild). Returns one line saying what was kept ('' when nothing was replaced)."""
    if old is None or old == new:
        return ""
    if RECORD in old:  # our own earlier build: its original (if any) is the one to keep
        original = original_of(old)
        if original is not None:
            new[ORIGINAL] = original
        if old.users == 0 and not old.use_fake_user:
            name = old.name
            bpy.data.materials.remove(old)
            return f"replaced the earlier Perturbed BRDF material {name!r}" + \
                (f"; the original {original.name!r} is kept" if original is not None else "")
        return f"the earlier Perturbed BRDF material {old.name!r} is still used elsewhere and kept"
    old.use_fake_user = True
    new[ORIGINAL] = old
    return f"kept the replaced material {old.name!r} in the file (fake user)"


def unpacked_warning(backend: str, images) -> str:
    """Why the render is wrong when OSL reads file images ('' when it is not): OpenImageIO's
    texture system mip-maps them by ray differentials, which the maps do not survive."""
    files = [i.name for i in images if i is not None and not i.packed_file and i.source == "FILE"]
    if backend != "osl" or not files:
        return ""
    return (f"unpacked map(s) {', '.join(files)} on the OSL backend: OpenImageIO mip-maps file images, "
            "so the render is filtered and wrong (turn on Pack Maps and bake again, or pack them)")
