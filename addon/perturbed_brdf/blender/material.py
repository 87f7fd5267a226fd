"""Material builders: the shader material (OSL script node with the shader text embedded, or
the node group), the artist's material on an object, and the lamp wiring.

Selector values come from ``core.contract`` (the core's names and order).
"""
from __future__ import annotations

import dataclasses
import json
from typing import Any

import bpy

from ..core import contract, lamps, osl_source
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
        from .node_group import object_scale_frame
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
#: Blender's lamp type -> the core's name (every type is wired).
LAMP_KIND = {v: k for k, v in lamps.BLENDER_TYPES.items()}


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


def managed(tree, role: str) -> list:
    return [n for n in tree.nodes if n.get(ROLE) == role]


#: On the first node of what follows the lamps' sum (a converted material's emission and
#: alpha): which of its inputs takes the sum.
SURFACE_INPUT = "perturbed_brdf_input"


def surface_input(tree, out):
    """Where the lamps' sum goes: the material output's Surface, or the input of the node
    (role ``surface``) that adds emission or mixes in transparency before it."""
    first = managed(tree, "surface")
    if first:
        return first[0].inputs[int(first[0].get(SURFACE_INPUT, 0))]
    return out.inputs["Surface"]


def _drive(sock, index, target_id, id_type: str, path: str, expression: str | None = None,
           extra: tuple = ()) -> None:
    """Drive ``sock`` (component ``index``) by ``path`` of ``target_id`` (the variable ``var``);
    ``extra``: more (name, id, id_type, path) variables for ``expression``. Expressions stay
    simple (no Python) so that a file renders without auto-run scripts."""
    fc = sock.driver_add("default_value", index) if index is not None else sock.driver_add("default_value")
    d = fc.driver
    d.type = "SCRIPTED" if expression else "AVERAGE"
    while d.variables:
        d.variables.remove(d.variables[0])
    for name, tid, tt, tp in (("var", target_id, id_type, path), *extra):
        v = d.variables.new()
        v.name = name
        v.type = "SINGLE_PROP"
        v.targets[0].id_type = tt
        v.targets[0].id = tid
        v.targets[0].data_path = tp
    if expression:
        d.expression = expression


def _clear_drivers(tree, node, keep: tuple[str, ...] = ()) -> None:
    """Remove the drivers of ``node``'s inputs, but those of the inputs named in ``keep``."""
    ad = tree.animation_data
    if not ad:
        return
    prefix = f'nodes["{node.name}"]'
    kept = {f'{prefix}.inputs[{_index(node, k)}].default_value' for k in keep}
    for fc in [f for f in ad.drivers if f.data_path.startswith(prefix) and f.data_path not in kept]:
        ad.drivers.remove(fc)


def _strip_wiring(tree, keep: tuple[str, ...] = ()):
    """Remove a previous wiring: every lamp node but the first (returned, its drivers cleared
    but those of ``keep``), the colour-temperature nodes and the sums."""
    nodes = managed(tree, "lamp")
    if not nodes:
        return None
    base = min(nodes, key=lambda n: n.get("perturbed_brdf_lamp_index", 0))
    for n in nodes + managed(tree, "lamp_colour"):
        _clear_drivers(tree, n, keep if n is base else ())
        if n is not base:
            tree.nodes.remove(n)
    for n in managed(tree, "sum"):
        tree.nodes.remove(n)
    return base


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


GEOMETRY = {"MESH", "CURVE", "SURFACE", "META", "FONT", "CURVES", "POINTCLOUD", "VOLUME"}


def _casts(o) -> bool:
    return o.type in GEOMETRY and not o.hide_render and getattr(o, "visible_shadow", True)


def shadow_casters(scene) -> list[str]:
    """Objects that can cast a shadow in ``scene``: renderable geometry visible to shadow rays,
    less a lone flat object (a plane cannot shadow itself)."""
    found = [o for o in scene.objects if _casts(o)]
    if len(found) == 1 and min(found[0].dimensions) == 0.0:
        return []
    return [o.name for o in found]


def has_shadow_casters(scene) -> bool:
    """``bool(shadow_casters(scene))``, stopping at the first object that settles it (the
    handler asks on every relevant update; a scene may hold 10 000 objects)."""
    first = None
    for o in scene.objects:
        if _casts(o):
            if first is not None or min(o.dimensions) > 0.0:
                return True
            first = o
    return False


def world_colour(world):
    """(id, id_type, path of the colour's component k, path of the strength or None) when
    ``world`` is a plain colour (a lone Background node, or no nodes), else None."""
    if world is None:
        return None
    if not getattr(world, "use_nodes", True) or world.node_tree is None:
        return world, "WORLD", "color[{k}]", None
    out = next((n for n in world.node_tree.nodes if n.bl_idname == "ShaderNodeOutputWorld"
                and n.is_active_output), None)
    links = out.inputs["Surface"].links if out is not None else ()
    bg = links[0].from_node if links else None
    if bg is None or bg.bl_idname != "ShaderNodeBackground" or any(i.is_linked for i in bg.inputs):
        return None
    base = f'node_tree.nodes["{bg.name}"].inputs'
    return world, "WORLD", base + "[0].default_value[{k}]", base + "[1].default_value"


def _temperature_colour(tree, node, lamp) -> None:
    """LightColor = the lamp's colour x Blackbody(its temperature), as Cycles lights it (4.5 on)."""
    bb = tree.nodes.new("ShaderNodeBlackbody")
    mul = tree.nodes.new("ShaderNodeVectorMath")
    mul.operation = "MULTIPLY"
    for n, dx in ((bb, -500), (mul, -300)):
        n[ROLE] = "lamp_colour"
        n.location = (node.location[0] + dx, node.location[1] - 380)
    _drive(bb.inputs["Temperature"], None, lamp.data, "LIGHT", "temperature")
    for k in range(3):
        _drive(mul.inputs[1], k, lamp.data, "LIGHT", f"color[{k}]")
    tree.links.new(bb.outputs["Color"], mul.inputs[0])
    tree.links.new(mul.outputs["Vector"], node.inputs["LightColor"])


def _strength(node, lamp) -> None:
    """Strength = energy x 2^exposure (4.5 on), 0 while the lamp is hidden for render."""
    extra = [("h", lamp, "OBJECT", "hide_render")]
    expr = "var * (1 - h)"
    if runtime.light_has("exposure"):
        extra.append(("x", lamp.data, "LIGHT", "exposure"))
        expr = "var * pow(2, x) * (1 - h)"
    _drive(node.inputs["Strength"], None, lamp.data, "LIGHT", "energy", expr, tuple(extra))


def _wire_one(tree, node, lamp, casters: list[str]) -> dict:
    """Drive one shader node by one lamp; returns what was built for it, and why."""
    kind = LAMP_KIND[lamp.data.type]
    has = {s.name for s in node.inputs}
    if "LightType" in has:
        node.inputs["LightType"].default_value = contract.value("LightType", kind)
    col = 2 if kind == "sun" else 3  # the lamp's +z (towards a sun), or its position
    for k in range(3):
        # RNA stores matrices column-major: the path [c][r] is Python's m[r][c]
        _drive(node.inputs["LightVector"], k, lamp, "OBJECT", f"matrix_world[{col}][{k}]")
        if "LightAxis" in has and kind in ("spot", "area"):
            _drive(node.inputs["LightAxis"], k, lamp, "OBJECT", f"matrix_world[2][{k}]", "-var")
    if kind == "spot":
        for sock in ("SpotSize", "SpotBlend"):
            if sock in has:
                _drive(node.inputs[sock], None, lamp.data, "LIGHT", "spot_size" if sock == "SpotSize" else "spot_blend")
    temperature = runtime.light_has("use_temperature") and lamp.data.use_temperature
    if temperature:
        _temperature_colour(tree, node, lamp)
    else:
        for link in node.inputs["LightColor"].links:  # copied from another lamp's node
            tree.links.remove(link)
        for k in range(3):
            _drive(node.inputs["LightColor"], k, lamp.data, "LIGHT", f"color[{k}]")
    _strength(node, lamp)
    out = {"name": lamp.name, "type": kind, "colour": "temperature" if temperature else "colour"}
    if node.bl_idname != "ShaderNodeScript":
        out["shadows"] = "none: node materials cannot trace shadow rays (SVM, EEVEE)"
    elif not lamp.data.use_shadow:
        node.inputs["Shadows"].default_value = 0
        out["shadows"] = "none: the lamp casts no shadow"
    elif not casters:
        node.inputs["Shadows"].default_value = 0
        out["shadows"] = "none: nothing in the scene can cast a shadow"
    else:
        _drive(node.inputs["Shadows"], None, lamp.data, "LIGHT", "use_shadow")
        out["shadows"] = "traced (the lamp casts shadows; casters: " + ", ".join(casters[:4]) + \
            (", ..." if len(casters) > 4 else "") + ")"
    return out


def _wire_ambient(node, record: dict, world, world_ambient: bool) -> str:
    """The base node's ambient: the world's plain colour (driven), else the material's own."""
    found = world_colour(world) if world_ambient else None
    if found is None:
        node.inputs["Ambient"].default_value = float(record.get("ambient", node.inputs["Ambient"].default_value))
        node.inputs["AmbientColor"].default_value = (1.0, 1.0, 1.0, 1.0)
        if not world_ambient:
            return "the material's Ambient (world ambient off)"
        return "the material's Ambient: the world is not a plain colour" if world else "the material's Ambient: no world"
    wid, wtype, colour, strength = found
    for k in range(3):
        _drive(node.inputs["AmbientColor"], k, wid, wtype, colour.format(k=k))
    if strength:
        _drive(node.inputs["Ambient"], None, wid, wtype, strength)
    else:
        node.inputs["Ambient"].default_value = 1.0
    return "the world's colour (kd x world radiance: a Lambert surface under an unoccluded uniform sky)"


def world_state(scene, world_ambient: bool) -> str:
    """What the ambient wiring is built for: the plain world it reads (a change re-wires)."""
    if not world_ambient or world_colour(scene.world) is None:
        return ""
    return scene.world.name


def in_use(ob) -> bool:
    """Whether ``ob`` is linked into the file's scenes rather than left over (deleted, or kept
    by a fake user only): its users are collection links. Unlike ``users_scene`` (about 1 ms
    an object in a 10 000-object scene) it costs nothing."""
    return ob.users > int(ob.use_fake_user)


def lamp_state(lamp, casters: bool) -> list:
    """What a lamp's wiring is built for, beyond what its drivers follow: a change re-wires."""
    alive = lamp is not None and lamp.type == "LIGHT" and in_use(lamp)
    if not alive:
        return [None]
    temp = bool(runtime.light_has("use_temperature") and lamp.data.use_temperature)
    return [lamp.name, lamp.data.type, temp, bool(casters and lamp.data.use_shadow)]


def wired_lamps(mat) -> list:
    """The lamp object (None where it is gone) that drives each of the material's lamp nodes,
    in wiring order: read off the drivers, so a renamed lamp is still found."""
    tree = mat.node_tree
    ad = tree.animation_data
    out = []
    for node in sorted(managed(tree, "lamp"), key=lambda n: n.get("perturbed_brdf_lamp_index", 0)):
        path = f'nodes["{node.name}"].inputs[{_index(node, "LightVector")}].default_value'
        fcs = [f for f in (ad.drivers if ad else ()) if f.data_path == path]
        ids = [v.targets[0].id for f in fcs for v in f.driver.variables]
        if not fcs:
            continue  # never wired
        out.append(next((i for i in ids if i is not None), None))
    return out


def _index(node, name: str) -> int:
    return next(i for i, s in enumerate(node.inputs) if s.name == name)


def wire_lights(mat: bpy.types.Material, lamp_objects: list, *, scene=None, world_ambient: bool = True) -> list[str]:
    """One shader node per lamp, driven by the lamp, summed into the output; the ambient
    term once, from the world's colour when it is plain (``world_ambient``). Idempotent: the
    nodes and drivers of a previous run are replaced. Records in ``mat["perturbed_brdf"]``
    what was built and why (``lamps``, ``lighting``). Returns the lamps wired."""
    scene = scene or bpy.context.scene
    tree = mat.node_tree
    base = _strip_wiring(tree)
    if base is None:
        raise ValueError(f"material {mat.name!r} was not built by Perturbed BRDF (no shader node of its own)")
    out = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    record = json.loads(mat[RECORD]) if RECORD in mat else {}
    casters = shadow_casters(scene)
    emissions, built = [], []
    from . import node_group
    for i, lamp in enumerate(lamp_objects):
        kind = LAMP_KIND[lamp.data.type]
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
        if spec is not None and spec.light_type != kind:
            # a specialized group is built for one lamp type: this lamp's twin, wiring kept
            twin = tree.nodes.new("ShaderNodeGroup")
            twin.node_tree = node_group.get(dataclasses.replace(spec, light_type=kind))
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
        built.append(_wire_one(tree, node, lamp, casters))
        emissions.append(node.outputs["Emission"])
    ambient = _wire_ambient(base, record, scene.world, world_ambient)
    acc = emissions[0]
    for i, e in enumerate(emissions[1:], 1):
        add = tree.nodes.new("ShaderNodeAddShader")
        add[ROLE] = "sum"
        add.location = (out.location[0] - 150, out.location[1] - 200 * i)
        tree.links.new(acc, add.inputs[0])
        tree.links.new(e, add.inputs[1])
        acc = add.outputs[0]
    tree.links.new(acc, surface_input(tree, out))
    kinds = sorted({b["type"] for b in built})
    record["lamps"] = [lamp.name for lamp in lamp_objects]
    record["lighting"] = {
        "state": [lamp_state(lamp, bool(casters)) for lamp in lamp_objects],
        "lamps": built, "ambient": ambient, "world_ambient": bool(world_ambient),
        "world": world_state(scene, world_ambient),
        "radiometry": record.get("radiometry", contract.DEFAULTS["Radiometry"]),
        "built": ("each lamp node evaluates only its own type's code (" + ", ".join(kinds) + ")"
                  + ("; no falloff code: only suns" if kinds == ["sun"] else ""))}
    mat[RECORD] = json.dumps(record)
    return record["lamps"]


def unwire_or_wire(mat: bpy.types.Material, lamp_objects: list, *, scene=None) -> list[str]:
    """Wire ``lamp_objects`` as the material was (its world-ambient choice kept); with none
    left, one unlit node remains (Strength 0, ambient kept), recorded as wired to no lamp."""
    record = json.loads(mat[RECORD]) if RECORD in mat else {}
    world_ambient = record.get("lighting", {}).get("world_ambient", True)
    if lamp_objects:
        return wire_lights(mat, lamp_objects, scene=scene, world_ambient=world_ambient)
    tree = mat.node_tree
    base = _strip_wiring(tree, keep=("Ambient", "AmbientColor"))  # the lamp's drivers go; the ambient's stay
    base.inputs["Strength"].default_value = 0.0
    base["perturbed_brdf_lamp"] = ""
    base.label = "Perturbed BRDF: no lamp"
    out = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    tree.links.new(base.outputs["Emission"], surface_input(tree, out))
    record["lamps"] = []
    record.setdefault("lighting", {})["state"] = []
    record["lighting"]["lamps"] = []
    mat[RECORD] = json.dumps(record)
    return []
