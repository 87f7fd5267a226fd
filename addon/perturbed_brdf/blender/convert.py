"""Convert Materials: an artist's textured Principled material to a Perturbed BRDF twin.

``analyse`` reads the material (``node_nav``): its Principled BSDF, the tangent-space Normal
Map node feeding its Normal and that node's image and strength, or the one reason it cannot be
converted. ``convert`` bakes the offset map from that image, copies the material (so the
artist's texture graph comes along, every image shared, nothing duplicated), replaces the
Principled BSDF and the Normal Map node by the shader fed from what fed them, mapped by
``core.pbr``, adds emission and alpha, and wires the lamps. The original stays as it was,
kept in the file by a fake user; the twin names it (``material.ORIGINAL``) and has a fake user
too, so that ``use`` switches every slot between the two without losing either.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import bpy

from ..core import bake, choice, contract, pbr
from . import baking, filtering, image_io, material, node_nav, props, runtime, wiring
from .node_expr import E

#: What Principled inputs the mapping reads, by the names Blender 4.2 to 5.0 use.
INPUTS = ("Base Color", "Metallic", "Roughness", "IOR", "Specular IOR Level", "Specular Tint",
          "Emission Color", "Emission Strength", "Alpha")
SUFFIX = " (Perturbed BRDF)"
CONVERTED = "converted"  # key in the twin's record: what it was converted from, and how


class Unconvertible(ValueError):
    """A material the converter leaves as it is; the message is the one-line reason."""


@dataclass
class Plan:
    """What ``analyse`` found in a material (node names: the copy has the same ones)."""

    material: str
    principled: str
    normal_map: str
    image_node: str
    image: bpy.types.Image
    strength: float
    uv_map: str
    notes: list[str] = field(default_factory=list)


def analyse(mat: bpy.types.Material) -> Plan:
    """The plan for ``mat``, or ``Unconvertible`` with the reason."""
    tree = mat.node_tree if mat is not None else None
    if tree is None or not getattr(mat, "use_nodes", True):
        raise Unconvertible("uses no nodes")
    if material.RECORD in mat:
        raise Unconvertible("is a Perturbed BRDF material already")
    out = node_nav.surface_output(tree)
    if out is None:
        raise Unconvertible("has no Material Output")
    surf = node_nav.source(out.inputs["Surface"]).node
    if surf is None or surf.bl_idname != "ShaderNodeBsdfPrincipled":
        what = f"a {surf.bl_label} node" if surf is not None else "nothing"
        raise Unconvertible(f"its surface is {what}, not a Principled BSDF")
    nsrc = node_nav.source(surf.inputs["Normal"]).node
    if nsrc is None:
        raise Unconvertible("has no normal map (nothing feeds the Principled BSDF's Normal)")
    if nsrc.bl_idname == "ShaderNodeBump":
        raise Unconvertible("its relief comes from a Bump node: bake its height image with Bake Offset Map "
                            "(Map: Height) and use Create Material")
    if nsrc.bl_idname == "ShaderNodeGroup":
        name = nsrc.node_tree.name if nsrc.node_tree else "?"
        raise Unconvertible(f"its normal comes through the node group {name!r}, which the converter does not read")
    if nsrc.bl_idname != "ShaderNodeNormalMap":
        raise Unconvertible(f"its normal comes from a {nsrc.bl_label} node, not a Normal Map node")
    if nsrc.space != "TANGENT":
        raise Unconvertible(f"its normal map is in {nsrc.space.lower().replace('_', ' ')} space; only tangent "
                            "space is converted")
    strength = node_nav.source(nsrc.inputs["Strength"])
    if strength.linked:
        raise Unconvertible("its Normal Map node's Strength is linked; only a constant strength is baked")
    tex = node_nav.source(nsrc.inputs["Color"]).node
    if tex is None or tex.bl_idname != "ShaderNodeTexImage":
        what = f"a {tex.bl_label} node" if tex is not None else "nothing"
        raise Unconvertible(f"its Normal Map node's colour comes from {what}, not an Image Texture")
    img = tex.image
    if img is None:
        raise Unconvertible("its normal map's Image Texture has no image")
    if img.source not in ("FILE", "GENERATED") or (img.size[0] == 0 and not img.has_data and
                                                   not image_io.ensure_loaded(img)):
        raise Unconvertible(f"its normal image {img.name!r} has no pixels (missing file?)")
    notes = []
    if node_nav.source(tex.inputs["Vector"]).linked:
        notes.append("the normal image's texture coordinates are linked: the offset map reads the same ones")
    return Plan(mat.name, surf.name, nsrc.name, tex.name, img, float(strength.value), nsrc.uv_map, notes)


# ------------------------------------------------------------------ the mapping as nodes

def _num(x) -> bool:
    return isinstance(x, (int, float))


def _col(x) -> bool:
    return isinstance(x, tuple)


def node_ops(e: E) -> pbr.Ops:
    """``pbr.Ops`` that fold constants in Python and make Math / Vector Math nodes for links,
    so that a constant roughness or metallic costs no node."""
    def scalar(op, f):
        return lambda a, b: f(a, b) if _num(a) and _num(b) else e.math(op, a, b)

    def colour(op, f):
        def g(a, b):
            if _col(a) and _col(b):
                return tuple(f(x, y) for x, y in zip(a, b))
            return e.vmath(op, a, b)
        return g

    def cscale(c, s):
        if _col(c) and _num(s):
            return tuple(x * s for x in c)
        return e.scale(c, s)
    return pbr.Ops(add=scalar("ADD", lambda a, b: a + b), sub=scalar("SUBTRACT", lambda a, b: a - b),
                   mul=scalar("MULTIPLY", lambda a, b: a * b), div=scalar("DIVIDE", lambda a, b: a / b),
                   max=scalar("MAXIMUM", max), min=scalar("MINIMUM", min),
                   cadd=colour("ADD", lambda a, b: a + b), csub=colour("SUBTRACT", lambda a, b: a - b),
                   cmul=colour("MULTIPLY", lambda a, b: a * b), cscale=cscale)


def _value(src: node_nav.Source):
    """A Source as the mapping takes it: the output socket, a number, or an RGB tuple."""
    if src.linked:
        return src.socket
    v = src.value
    return tuple(float(x) for x in v[:3]) if isinstance(v, tuple) else float(v)


# ------------------------------------------------------------------ conversion

def users_of(mat: bpy.types.Material) -> list:
    """The objects whose slots hold ``mat``."""
    return [o for o in bpy.data.objects if any(sl.material == mat for sl in getattr(o, "material_slots", ()))]


def twin_of(mat: bpy.types.Material):
    """The Perturbed BRDF twin converted from ``mat`` earlier (None when there is none)."""
    return next((m for m in bpy.data.materials if material.original_of(m) == mat and CONVERTED
                 in json.loads(m.get(material.RECORD, "{}"))), None)


def _filtered(mat, plan, settings, scene, interpolation: str, neighbours: dict | None,
              exponent: float, unit_texels: bool = True) -> tuple[str, dict]:
    """``choice.choose_filtered`` for a material: its map read with the artist's
    ``interpolation``, the largest footprint over the objects that use it (unknown where the
    artist's texture coordinates, a Mapping node, reach the map), the baked map's ``neighbours``
    and the largest ``exponent`` its roughness gives."""
    mapped = node_nav.source(mat.node_tree.nodes[plan.image_node].inputs["Vector"]).linked
    worst = None
    if not mapped:
        for ob in users_of(mat):
            m = filtering.texels_per_pixel(ob, scene, plan.image)["max_texels_per_pixel"]
            worst = m if worst is None or (m is not None and m > worst) else worst
    return choice.choose_filtered(settings.method, getattr(settings, "filtered", choice.AUTO),
                                  filters=interpolation != "Closest", max_texels_per_pixel=worst,
                                  neighbours=neighbours, exponent=exponent, unit_texels=unit_texels)


@dataclass
class _Maps:
    """The images a twin reads and what was chosen for them (``_maps``)."""

    offset: bpy.types.Image
    normal: bpy.types.Image
    layout: str
    filtered: str
    why: dict
    neighbours: dict | None
    interpolation: str
    warnings: list[str] = field(default_factory=list)
    layout_reason: str = ""


def _reads_own_map(plan, settings) -> bool:
    """Whether the twin may read the artist's normal map itself as its offset map (the normal
    layout): asked for, or Auto's choice for the exact method where the map is integer (8 or 16
    bits), whose filtered reads only the artist's own image gives as classic gets them."""
    if settings.layout == bake.NORMAL_LAYOUT:
        return True
    return (settings.method == "exact" and settings.layout == bake.DEFAULT_LAYOUT and not plan.image.is_float
            and getattr(settings, "filtered", choice.AUTO) == choice.AUTO)


def _maps(mat, plan, settings, scene, folder: Path, exponent: float, progress, bakes: dict | None) -> _Maps:
    """The twin's offset and classic images, baked where needed (``bakes`` shares them between
    calls), with the Filtered choice. Where the reads filter an integer map (Auto's choice would
    renormalize) or the normal layout is asked for, and the artist's map serves classic as it is,
    the offset map is the artist's map itself: filtered exactly as classic's is, nothing baked."""
    classic = settings.method == "classic"
    interpolation = mat.node_tree.nodes[plan.image_node].interpolation
    opts = baking.options_from_settings(settings, source="normal", convention="opengl", flip_x=False,
                                        normal_strength=plan.strength)
    # the classic image: the artist's own, unless Blender reads it as colour or the strength
    # changes it (then the bake writes one beside the offset map)
    normal_out = plan.strength != 1.0 or not baking.is_data(plan.image)
    neighbours = None
    if not classic and not normal_out and _reads_own_map(plan, settings):
        neighbours = _neighbours_of(plan.image, opts, bakes)
        asked = settings.layout == bake.NORMAL_LAYOUT
        # (Auto's switch is judged as the default layout's Filtered choice would be)
        filtered, fwhy = _filtered(mat, plan, settings, scene, interpolation, neighbours, exponent,
                                   unit_texels=plan.image.is_float or not asked)
        if asked or filtered == "renormalize":
            return _Maps(plan.image, plan.image, bake.NORMAL_LAYOUT, filtered, fwhy, neighbours, interpolation,
                         layout_reason="" if asked else (
                             "the reads filter this integer normal map: its own image, read as classic "
                             "reads it, is the offset map (the normal layout), and nothing is baked"))
    offset, normal, warnings = _baked(plan, opts, folder, normal_out, settings.pack_map, progress, bakes, neighbours)
    neighbours = None if classic else baking.map_neighbours(offset)
    filtered, fwhy = _filtered(mat, plan, settings, scene, interpolation, neighbours, exponent,
                               unit_texels=opts.layout != bake.NORMAL_LAYOUT or offset.is_float)
    return _Maps(offset, normal, opts.layout, filtered, fwhy, neighbours, interpolation, warnings)


def _neighbours_of(image, opts, bakes: dict | None) -> dict:
    """``baking.image_neighbours``, measured once per image and options in ``bakes``."""
    if bakes is None:
        return baking.image_neighbours(image, opts)
    key = ("neighbours", image.name, repr(opts))
    if key not in bakes:
        bakes[key] = baking.image_neighbours(image, opts)
    return bakes[key]


def _baked(plan, opts, folder: Path, normal_out: bool, pack: bool, progress, bakes: dict | None,
           neighbours: dict | None = None):
    """(offset map, classic image, the bake's warnings), baked once per key in ``bakes``. A
    normal-layout offset map is a normal map: it serves classic too, with no second file.
    ``neighbours``: the source's, measured already (the bake then skips its first pass)."""
    own_normal = opts.layout == bake.NORMAL_LAYOUT  # then the offset map is classic's image too
    write_normal = normal_out and not own_normal
    stem = bpy.path.clean_name(f"{Path(plan.image.name).stem}")
    key = (plan.image.name, repr(opts), write_normal, str(folder), bool(pack))
    if bakes is not None and key in bakes:
        offset, normal, _ = bakes[key]
        return offset, normal, []
    result = baking.bake_image(plan.image, opts, folder, write_normal, progress, stem=stem, neighbours=neighbours)
    offset = baking.load_map(result.output, pack, opts.layout)
    if own_normal and normal_out:
        normal = offset
    else:
        normal = baking.load_map(result.normal_output, pack) if result.normal_output else plan.image
    if bakes is not None:
        bakes[key] = (offset, normal, result.warnings)
    return offset, normal, result.warnings


def convert(mat: bpy.types.Material, settings, folder: Path, *, backend: str, lamps: list, scene,
            progress=None, bakes: dict | None = None) -> tuple[bpy.types.Material, list[tuple[str, str]]]:
    """The twin of ``mat`` (see the module's docstring) and (level, line) pairs on what it did
    (level INFO or WARNING, as an operator reports them); raises ``Unconvertible`` (nothing
    changed) or ``baking.BakeInputError`` / ``ImageError``. ``bakes``: a dict kept between
    calls, so that twins of one material for several variants bake each map once."""
    plan = analyse(mat)
    lines = [("INFO", n) for n in plan.notes]
    classic = settings.method == "classic"
    layout = None if classic else settings.layout
    # the sines for the largest exponent the roughness can give; chosen before anything is made
    rough = node_nav.source(mat.node_tree.nodes[plan.principled].inputs["Roughness"])
    worst_n = pbr.N_MAX if rough.linked else float(pbr.exponent(rough.value))
    sine_g, sine_dg, why = choice.choose_sines(settings.method, layout, worst_n, props.budget(settings),
                                               settings.sine_g, settings.sine_dg)
    maps = _maps(mat, plan, settings, scene, folder, worst_n, progress, bakes)
    offset, normal, filtered, fwhy, neighbours = maps.offset, maps.normal, maps.filtered, maps.why, maps.neighbours
    interpolation = maps.interpolation
    lines += [("WARNING", w) for w in maps.warnings]
    if not classic and maps.layout != layout:
        why.update(layout=maps.layout, layout_reason=maps.layout_reason)
    layout = None if classic else maps.layout
    why.update(filtered=filtered, filtered_reason=fwhy["filtered"], neighbours=neighbours,
               interpolation=interpolation)

    twin = mat.copy()
    twin.name = mat.name + SUFFIX
    tree = twin.node_tree
    bsdf = tree.nodes[plan.principled]
    srcs = {name: node_nav.source(bsdf.inputs[name]) for name in INPUTS if name in bsdf.inputs}
    vector = node_nav.source(tree.nodes[plan.image_node].inputs["Vector"])
    old_out = node_nav.surface_output(tree)
    displacement = node_nav.source(old_out.inputs["Displacement"]) if old_out else node_nav.Source()
    for n in [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"] + \
            [tree.nodes[plan.principled], tree.nodes[plan.normal_map]]:
        tree.nodes.remove(n)
    tex = tree.nodes[plan.image_node]
    if not any(lk.to_node != tex for o in tex.outputs for lk in o.links):
        tree.nodes.remove(tex)  # it fed the Normal Map node alone

    e = E(tree)
    e.stage("Principled -> Blinn-Phong (core.pbr)")
    ops = node_ops(e)
    v = {k: _value(s) for k, s in srcs.items()}
    n = pbr.exponent(v["Roughness"], ops)
    kd = pbr.diffuse_colour(v["Base Color"], v["Metallic"], ops)
    ks = pbr.specular_colour(v["Base Color"], v["Metallic"], v["IOR"], v["Specular IOR Level"],
                             v["Specular Tint"], n, ops)
    for node in tree.nodes:
        if node.parent == e.frame:
            node.location = (node.location[0] - 2400, node.location[1] - 600)
    consts = {k: x for k, x in (("DiffuseColor", kd), ("SpecularColor", ks), ("Exponent", n))
              if not isinstance(x, bpy.types.NodeSocket)}
    links = {k: x for k, x in (("DiffuseColor", kd), ("SpecularColor", ks), ("Exponent", n))
             if isinstance(x, bpy.types.NodeSocket)}
    sockets = material.settings_to_sockets(
        settings.method, sine_g, sine_dg, layout=layout or "cos_sin_tilt",
        radiometry=getattr(settings, "radiometry", contract.DEFAULTS["Radiometry"]), filtered=filtered,
        Ambient=float(settings.ambient), LightVector=(0.3, -0.4, 0.866),
        ObjectScale=int(material.uneven_scale(users_of(mat))), **consts)
    kw = {"normal_image": normal} if classic else {"offset_image": offset}
    _, node = material.shader_material(twin.name, backend=backend, uv_map=plan.uv_map, sockets=sockets,
                                       links=links, into=twin, **kw)
    node[material.ROLE] = "lamp"
    out = node_nav.surface_output(tree)
    for t in tree.nodes:
        if t.bl_idname == "ShaderNodeTexImage" and t.label in ("OffsetMap", "NormalMap"):
            t.interpolation = interpolation  # the map read as the artist's normal map was
            if vector.linked:  # the artist's texture coordinates (a Mapping node, another UV map)
                tree.links.new(vector.socket, t.inputs["Vector"])
    if displacement.linked:
        tree.links.new(displacement.socket, out.inputs["Displacement"])
    extras = _surface_chain(tree, node, out, v)

    record = dict(why, backend=backend, uv_map=plan.uv_map, ambient=float(settings.ambient),
                  object_scale=bool(sockets["ObjectScale"]),
                  radiometry=getattr(settings, "radiometry", contract.DEFAULTS["Radiometry"]),
                  bump_correction=runtime.bump_correction())
    record[CONVERTED] = {"from": mat.name, "normal_image": plan.image.name, "normal_strength": plan.strength,
                         "mapping": pbr.MAPPING, "textured": sorted(k for k, s in srcs.items() if s.linked),
                         "added": extras, "offset_map": offset.name}
    twin[material.RECORD] = json.dumps(record)
    twin[material.ORIGINAL] = mat
    mat.use_fake_user = True  # kept in the file whichever of the two the slots use
    twin.use_fake_user = True
    if lamps:
        wiring.wire_lights(twin, lamps, scene=scene, world_ambient=settings.world_ambient)
    return twin, lines


def _surface_chain(tree, node, out, v: dict) -> list[str]:
    """Emission added and alpha mixed in after the lamps' sum, where the material has them;
    returns what was added. The first node of the chain has role ``surface``."""
    chain = []
    strength, colour = v.get("Emission Strength", 0.0), v.get("Emission Color", (0.0, 0.0, 0.0))
    if not (_num(strength) and strength == 0.0) and not (_col(colour) and max(colour) == 0.0):
        em = tree.nodes.new("ShaderNodeEmission")
        for sock, x in (("Color", colour), ("Strength", strength)):
            if isinstance(x, bpy.types.NodeSocket):
                tree.links.new(x, em.inputs[sock])
            else:
                em.inputs[sock].default_value = (*x, 1.0) if _col(x) else x
        add = tree.nodes.new("ShaderNodeAddShader")
        tree.links.new(em.outputs[0], add.inputs[1])
        em.location, add.location = (out.location[0] - 300, out.location[1] - 250), (out.location[0] - 150, out.location[1])
        chain.append((add, 0, "emission"))
    alpha = v.get("Alpha", 1.0)
    if not (_num(alpha) and alpha >= 1.0):
        clear = tree.nodes.new("ShaderNodeBsdfTransparent")
        mix = tree.nodes.new("ShaderNodeMixShader")
        if isinstance(alpha, bpy.types.NodeSocket):
            tree.links.new(alpha, mix.inputs["Fac"])
        else:
            mix.inputs["Fac"].default_value = alpha
        tree.links.new(clear.outputs[0], mix.inputs[1])
        clear.location, mix.location = (out.location[0] - 300, out.location[1] + 200), (out.location[0] - 100, out.location[1] + 100)
        chain.append((mix, 2, "alpha"))
    if not chain:
        return []
    for n, *_ in chain:
        n[material.ROLE] = "chain"
    first = chain[0][0]
    first[material.ROLE] = "surface"
    first[wiring.SURFACE_INPUT] = chain[0][1]
    for (a, _, _), (b, k, _) in zip(chain, chain[1:]):
        tree.links.new(a.outputs[0], b.inputs[k])
    tree.links.new(node.outputs["Emission"], first.inputs[chain[0][1]])
    tree.links.new(chain[-1][0].outputs[0], out.inputs["Surface"])
    return [what for *_, what in chain]


# ------------------------------------------------------------------ switching

def use(objects, which: str) -> int:
    """Every slot of ``objects`` that has a Perturbed BRDF material with an original (Convert's
    twins, and Create Material's on the object it was built on) to ``which`` ("original" or
    "perturbed"); returns the number of slots switched. Both materials stay in the file."""
    twins = {}
    for m in bpy.data.materials:
        orig = material.original_of(m)
        if orig is not None and material.RECORD in m:
            twins.setdefault(orig.name, []).append(m)
    ours = {t.name for ts in twins.values() for t in ts}
    switched = 0
    for ob in objects:
        for slot in getattr(ob, "material_slots", ()):
            m = slot.material
            if m is None:
                continue
            if which == "original" and m.name in ours:
                slot.material = material.original_of(m)
                switched += 1
            elif which == "perturbed":
                # a converted twin stands in for its original everywhere; Create Material's only on
                # the object it was built for (another object may share the original)
                fit = [t for t in twins.get(m.name, ()) if CONVERTED in json.loads(t[material.RECORD])
                       or t.get(material.BUILT_ON) == ob]
                if fit:
                    slot.material = fit[0]
                    switched += 1
    return switched
