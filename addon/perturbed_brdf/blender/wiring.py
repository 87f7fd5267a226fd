"""Lamp and world wiring of a Perturbed BRDF material: one shader node per lamp, driven by the
lamp's transform, colour, energy and shape, summed into the surface, with the world's plain
colour as the ambient term; and what the wiring records (the lamps, their state, the shadow
casters) so that ``lamp_sync`` knows when to wire again.
"""
from __future__ import annotations

import dataclasses
import json

import bpy

from ..core import contract, lamps
from . import eevee_shadow, runtime, shadowed_surface
from .material import RECORD, ROLE

#: Blender's lamp type -> the core's name (every type is wired).
LAMP_KIND = {v: k for k, v in lamps.BLENDER_TYPES.items()}


def managed(tree, role: str) -> list:
    return [n for n in tree.nodes if n.get(ROLE) == role]


#: On the first node of what follows the lamps' sum (a converted material's emission and
#: alpha): which of its inputs takes the sum.
SURFACE_INPUT = "perturbed_brdf_input"


def material_output(tree):
    """The material's own Material Output (not the EEVEE branch's)."""
    return next(n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"
                and n.get(ROLE) != eevee_shadow.OUTPUT_ROLE)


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


def freeze_drivers(materials) -> int:
    """Replace every driver of the ``materials``' node trees by the value it has now (the
    depsgraph evaluated first); returns how many. For renders in which nothing moves: a driven
    socket makes Cycles sync the material again, and OSL compile its shader again, whenever the
    scene is tagged (a render at new samples is), which is the costliest part of a counted
    render. The shader Cycles builds is the same, since a driver only sets a socket's value."""
    driven = [m for m in materials if m and m.node_tree and m.node_tree.animation_data
              and m.node_tree.animation_data.drivers]
    if not driven:  # nothing to evaluate (bench-osl's emission plane)
        return 0
    depsgraph = bpy.context.evaluated_depsgraph_get()
    n = 0
    for mat in driven:
        tree = mat.node_tree
        ad = tree.animation_data
        evaluated = mat.evaluated_get(depsgraph).node_tree
        for fc in list(ad.drivers):
            owner, attr = fc.data_path.rsplit(".", 1)
            value, index = getattr(evaluated.path_resolve(owner), attr), fc.array_index
            ad.drivers.remove(fc)
            target = tree.path_resolve(owner)
            if isinstance(value, (int, float, bool, str)):
                setattr(target, attr, value)
            else:  # one component of a vector or colour socket
                getattr(target, attr)[index] = value[index]
            n += 1
    return n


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


#: A node material's shadows, where the lamp casts them (``shadowed_surface``).
NODE_SHADOWS = ("the engine's own: Cycles' shadow rays (SVM and OSL, the CPU and every GPU) and EEVEE's "
                "shadow maps, through a Diffuse BSDF lit by the lamp")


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
    osl = node.bl_idname == "ShaderNodeScript"
    if not lamp.data.use_shadow or not casters:
        if osl:
            node.inputs["Shadows"].default_value = 0
        out["shadows"] = "none: the lamp casts no shadow" if not lamp.data.use_shadow else \
            "none: nothing in the scene can cast a shadow"
    elif not osl:
        out["shadows"] = NODE_SHADOWS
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


def _wire_eevee_shadows(tree, nodes, built: list[dict], out, into, unwired: list[str]) -> str:
    """EEVEE's branch of a node material, with the visibility where a wired lamp casts a shadow
    on it (a lamp or caster added later re-wires, ``lamp_state``); returns the case in words.
    ``unwired``: the scene's other lamps that render, whose light EEVEE counts as the wired ones'."""
    if nodes[0].bl_idname == "ShaderNodeScript":
        eevee_shadow.strip(tree)
        return "EEVEE shadows: none (OSL renders in Cycles only)"
    if not eevee_shadow.can_build(nodes):
        eevee_shadow.strip(tree)
        return "EEVEE shadows: none (a group from an older version: Create Material again)"
    # without a shadow to receive, the branch still gives EEVEE the lobes as it lights its own
    # BSDFs (Cycles' bump correction is 2-4 % off EEVEE's on 4.2: docs/eevee_shadows.md)
    shadowed = any(b["shadows"] == NODE_SHADOWS for b in built)
    case = eevee_shadow.build(tree, nodes, out, into, shadowed)
    return case + (_unwired_note(unwired) if unwired and shadowed else "")


def _unwired_note(unwired: list[str]) -> str:
    return (f"; approximate while {', '.join(unwired[:3])}{', ...' if len(unwired) > 3 else ''} lights the "
            "scene unwired (wire every lamp)")


def _emission_sum(tree, emissions, out, into) -> None:
    """The lamp nodes' emissions added into ``into``: the unshadowed surface."""
    acc = emissions[0]
    for i, e in enumerate(emissions[1:], 1):
        add = tree.nodes.new("ShaderNodeAddShader")
        add[ROLE] = "sum"
        add.location = (out.location[0] - 150, out.location[1] - 200 * i)
        tree.links.new(acc, add.inputs[0])
        tree.links.new(e, add.inputs[1])
        acc = add.outputs[0]
    tree.links.new(acc, into)


def _wire_cycles_surface(tree, nodes, emissions, built: list[dict], out, into, unwired: list[str],
                         world_ambient: bool) -> str:
    """The surface Cycles renders: the shadowed one (``shadowed_surface``) where a wired lamp
    casts a shadow on a node material, else the lamps' emissions (exact, and no light sampled);
    ``world_ambient``: the ambient is driven by the scene's plain world. Returns the case in words."""
    shadowed_surface.strip_cycles(tree)
    if nodes[0].bl_idname == "ShaderNodeScript":
        _emission_sum(tree, emissions, out, into)
        return "Cycles shadows: traced by the OSL shader (Cycles on the CPU; on OptiX OSL's trace() finds nothing)"
    if not any(b["shadows"] == NODE_SHADOWS for b in built):
        _emission_sum(tree, emissions, out, into)
        return "Cycles shadows: none (no wired lamp casts a shadow here)"
    if not shadowed_surface.can_build(nodes):
        _emission_sum(tree, emissions, out, into)
        return "Cycles shadows: none (a group from an older version: Create Material again)"
    loc = (into.node.location[0] - 200, into.node.location[1] - 300)
    tree.links.new(shadowed_surface.cycles_surface(tree, nodes, loc, world_ambient), into)
    case = shadowed_surface.case("Cycles", len(nodes))
    return case + (_unwired_note(unwired) if unwired else "")


def light_linked(lamp) -> bool:
    """Whether ``lamp`` uses light or shadow linking (Blender 4.0 on): a receiver or blocker
    collection that chooses which objects it lights or which shadow it."""
    links = getattr(lamp, "light_linking", None)
    return links is not None and (links.receiver_collection is not None or links.blocker_collection is not None)


def refuse_linked(lamp_objects) -> None:
    """``ValueError`` (one line) where a lamp uses light linking, which the wiring does not
    follow: the material would count that lamp's light on every object it is wired to, while
    Cycles lets it light only some (``docs/cycles_shadows.md``)."""
    linked = [o.name for o in lamp_objects if light_linked(o)]
    if linked:
        raise ValueError(f"lamp(s) {', '.join(linked)} use light linking, which Perturbed BRDF does not follow: "
                         "clear their Light Linking (Object properties) or leave them out of Wire Lights")


def wire_lights(mat: bpy.types.Material, lamp_objects: list, *, scene=None, world_ambient: bool = True) -> list[str]:
    """One shader node per lamp, driven by the lamp, summed into the output; the ambient
    term once, from the world's colour when it is plain (``world_ambient``). Idempotent: the
    nodes and drivers of a previous run are replaced. Records in ``mat["perturbed_brdf"]``
    what was built and why (``lamps``, ``lighting``). Returns the lamps wired."""
    scene = scene or bpy.context.scene
    refuse_linked(lamp_objects)  # before anything changes
    tree = mat.node_tree
    base = _strip_wiring(tree)
    if base is None:
        raise ValueError(f"material {mat.name!r} was not built by Perturbed BRDF (no shader node of its own)")
    out = material_output(tree)
    record = json.loads(mat[RECORD]) if RECORD in mat else {}
    casters = shadow_casters(scene)
    emissions, built = [], []
    from . import node_group
    if base.bl_idname == "ShaderNodeGroup":  # a group an older version built lacks outputs
        node_group.refresh(base)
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
                runtime.set_script(node, base.script)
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
    into = surface_input(tree, out)
    unwired = [o.name for o in scene.objects if o.type == "LIGHT" and not o.hide_render and o not in lamp_objects]
    nodes = [e.node for e in emissions]
    from_world = bool(world_ambient and world_colour(scene.world) is not None)
    cycles = _wire_cycles_surface(tree, nodes, emissions, built, out, into, unwired, from_world)
    eevee = _wire_eevee_shadows(tree, nodes, built, out, into, unwired)
    kinds = sorted({b["type"] for b in built})
    record["lamps"] = [lamp.name for lamp in lamp_objects]
    record["lighting"] = {
        "state": [lamp_state(lamp, bool(casters)) for lamp in lamp_objects],
        "lamps": built, "ambient": ambient, "world_ambient": bool(world_ambient),
        "world": world_state(scene, world_ambient),
        "radiometry": record.get("radiometry", contract.DEFAULTS["Radiometry"]), "eevee": eevee, "cycles": cycles,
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
    out = material_output(tree)
    tree.links.new(base.outputs["Emission"], surface_input(tree, out))
    eevee_shadow.strip(tree)  # no lamp light to shadow: EEVEE renders the material's own output
    shadowed_surface.strip_cycles(tree)
    record["lamps"] = []
    record.setdefault("lighting", {})["state"] = []
    record["lighting"]["lamps"] = []
    mat[RECORD] = json.dumps(record)
    return []
