"""EEVEE's shadows on a node material: a second Material Output, for EEVEE alone, whose surface
is the lamps' light times a visibility that EEVEE itself computes (``shadowed_surface`` states
the identity this and the Cycles surface are built from).

EEVEE shadows the BSDFs it lights, not an emission. So beside the material a white Diffuse
BSDF on the material's shading normal goes through *Shader to RGB*: EEVEE lights it with its
own lamps, shadow maps (hard or soft, Cast Shadow and hidden lamps followed) and world. Less
the world's light on a white surface (``AmbientWhite``) and divided by the same surface's
unshadowed light as the lamp nodes compute it (``Irradiance``), that is the share of the
lamps' light that reaches the point, per colour channel:

    V = min(max(S - A, 0) / sum_i E_i, 1),        surface = ambient + V * sum_i Direct_i

EEVEE's deferred G-buffer clamps a closure colour above 8, which a highlight's ratio exceeds:
so EEVEE gets this visibility, not Cycles' ratio as a BSDF colour. Cycles renders the other
output (target All): an exact-target output wins over an All one in Blender.
"""
from __future__ import annotations

from . import shadowed_surface as ss
from .material import ROLE

OUTPUT_ROLE = "eevee"
#: the nodes the branch needs from each lamp node (a group from an older file has none)
NEEDS = ("Direct", "Irradiance", "AmbientLight", "AmbientWhite")


def strip(tree) -> None:
    """Remove a previous branch (the EEVEE output and everything built for it)."""
    for n in [n for n in tree.nodes if n.get(ROLE) == OUTPUT_ROLE]:
        tree.nodes.remove(n)


def can_build(lamp_nodes) -> bool:
    """Whether every lamp node is a group with the outputs the branch reads."""
    return ss.can_build(lamp_nodes, NEEDS)


def _new(tree, idname: str, loc, **props):
    return ss.new_node(tree, idname, OUTPUT_ROLE, loc, **props)


def _op(tree, operation, a, b, loc):
    return ss.vector_op(tree, OUTPUT_ROLE, operation, a, b, loc)


def _sum(tree, sockets, loc):
    return ss.lamp_sum(tree, sockets, OUTPUT_ROLE, loc)


def _chain(tree, first_input):
    """The converted material's nodes after the lamps' sum (emission, alpha), in order, as
    (node, index of the input the previous one feeds), ending before the Material Output."""
    out, sock = [], first_input
    while sock is not None and sock.node.bl_idname != "ShaderNodeOutputMaterial":
        node = sock.node
        out.append((node, next(i for i, s in enumerate(node.inputs) if s == sock)))
        links = node.outputs[0].links
        sock = links[0].to_socket if links else None
    return out


def _copy(tree, node, loc):
    twin = _new(tree, node.bl_idname, loc)
    for a, b in zip(node.inputs, twin.inputs):
        if a.is_linked:
            tree.links.new(a.links[0].from_socket, b)
        elif hasattr(a, "default_value"):
            b.default_value = a.default_value
    return twin


def _visibility(tree, lamp_nodes, x, y):
    """V = min(max(S - A, 0) / sum_i E_i, 1): the share of the lamps' light EEVEE lets through."""
    irradiance = _sum(tree, [n.outputs["Irradiance"] for n in lamp_nodes], (x - 900, y - 200))
    diffuse = _new(tree, "ShaderNodeBsdfDiffuse", (x - 1100, y - 400))
    diffuse.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    tree.links.new(lamp_nodes[0].outputs["ShadingNormal"], diffuse.inputs["Normal"])
    to_rgb = _new(tree, "ShaderNodeShaderToRGB", (x - 900, y - 400))
    tree.links.new(diffuse.outputs["BSDF"], to_rgb.inputs["Shader"])
    lamps_only = _op(tree, "SUBTRACT", to_rgb.outputs["Color"], lamp_nodes[0].outputs["AmbientWhite"],
                     (x - 700, y - 400))
    clip = _op(tree, "MAXIMUM", lamps_only, (0.0, 0.0, 0.0), (x - 550, y - 400))
    seen = _op(tree, "DIVIDE", clip, irradiance, (x - 400, y - 300))  # 0 where E is 0
    # at most 1: a world that is not a plain colour lights the white surface beyond the ambient
    # the material knows (AmbientWhite); in the open that light is not the lamps'
    return _op(tree, "MINIMUM", seen, (1.0, 1.0, 1.0), (x - 325, y - 250))


def build(tree, lamp_nodes, out, surface_input, shadowed: bool = True) -> str:
    """Build the EEVEE branch for ``lamp_nodes`` (wired, in order); ``out``: the material's own
    output (target All), ``surface_input``: where the lamps' sum enters it (the input of a
    converted material's emission/alpha chain, or the output's Surface). ``shadowed`` False:
    no visibility (no lamp casts a shadow here), only the lobes as EEVEE lights them (no bump
    correction). Returns the case."""
    strip(tree)
    x, y = out.location[0], out.location[1] - 700
    light = _sum(tree, [n.outputs["Direct"] for n in lamp_nodes], (x - 900, y))
    if shadowed:
        light = _op(tree, "MULTIPLY", _visibility(tree, lamp_nodes, x, y), light, (x - 250, y - 200))
    # the ambient added once, by the first lamp node
    total = _op(tree, "ADD", lamp_nodes[0].outputs["AmbientLight"], light, (x - 100, y - 150))
    emission = _new(tree, "ShaderNodeEmission", (x + 50, y - 150))
    tree.links.new(total, emission.inputs["Color"])
    emission.inputs["Strength"].default_value = 1.0
    shader = emission.outputs["Emission"]
    for i, (node, k) in enumerate(_chain(tree, surface_input)):
        twin = _copy(tree, node, (x + 200 + 150 * i, y - 150))
        tree.links.new(shader, twin.inputs[k])
        shader = twin.outputs[0]
    eevee_out = _new(tree, "ShaderNodeOutputMaterial", (x + 500, y - 150), target="EEVEE")
    eevee_out.label = "EEVEE: shadowed (Perturbed BRDF)" if shadowed else "EEVEE (Perturbed BRDF)"
    tree.links.new(shader, eevee_out.inputs["Surface"])
    out.is_active_output = True  # the material's own output stays the one Cycles and tools read
    return case(len(lamp_nodes)) if shadowed else "EEVEE shadows: none (no wired lamp casts a shadow here)"


def case(lamps: int) -> str:
    """What the EEVEE branch gives, in words, for a material wired to ``lamps`` lamps."""
    return ss.case("EEVEE", lamps)
