"""Shadows on a node material from the engine's own lamps: the one identity both engines'
shadowed surfaces are built from.

A node material evaluates its wired lamps itself (each lamp node's ``Direct_i``), and no engine
shadows light that a material computes. Both engines do light and shadow a white Diffuse BSDF
on the material's shading normal: per lamp it receives ``V_i E_i``, the lamp's visibility times
its unshadowed light on that surface (``E_i``; each lamp node computes it as the engine does).
So the lamps' light, shadowed, is

    sum_i V_i E_i * (sum_i Direct_i / sum_i E_i)

With one lamp that is ``V Direct`` for every method and lobe; with several, the diffuse lobes
that are Lambert on the shading normal (classic's, the exact method's) are exact and a highlight
where one lamp's shadow falls in another's light takes the lamps' shared visibility. Where the
shading normal faces away from every lamp there is nothing to divide by: the light is 0 there.

* **Cycles** (SVM on every GPU and the CPU, and OSL): the Diffuse BSDF's colour is the ratio
  ``r = sum Direct_i / sum E_i`` (Cycles takes a closure colour above 1 as it comes) and Cycles'
  own next-event estimation and shadow rays do the rest: soft shadows, area lamps, Cast Shadow,
  hidden lamps, transparent casters and shadow catchers as Cycles treats them
  (``cycles_surface``). The world and bounced light reach that diffuse too, scaled by ``r``;
  the constant ambient the material adds is compensated where the world is what it assumes
  (docs/cycles_shadows.md measures the choice).
* **EEVEE**: the same white diffuse through *Shader to RGB* gives ``S = sum V_i E_i + world``
  (``eevee_shadow``); EEVEE's G-buffer would clamp a closure colour above 8, so there the ratio
  is not a BSDF colour but ``V = min(max(S - A, 0) / sum E_i, 1)`` times ``sum Direct_i``.
"""
from __future__ import annotations

from .material import ROLE

#: the role of the nodes of the Cycles surface (removed with the wiring)
CYCLES_ROLE = "cycles_shadow"
#: the outputs each lamp node must have for the Cycles surface
NEEDS = ("Radiance", "AmbientLight", "AmbientWhite", "ShadingNormal", "CyclesIrradiance")


def new_node(tree, idname: str, role: str, loc, **props):
    """A node of ``role`` at ``loc`` with ``props`` set."""
    n = tree.nodes.new(idname)
    n[ROLE] = role
    n.location = loc
    for k, v in props.items():
        setattr(n, k, v)
    return n


def vector_op(tree, role: str, operation: str, a, b, loc):
    """``a operation b`` (Vector Math; each a socket or a value): its output socket."""
    n = new_node(tree, "ShaderNodeVectorMath", role, loc, operation=operation)
    for sock, v in zip(n.inputs, (a, b)):
        if hasattr(v, "links"):  # a socket
            tree.links.new(v, sock)
        else:
            sock.default_value = v
    return n.outputs[0]


def lamp_sum(tree, sockets, role: str, loc):
    """The sum of ``sockets`` (one per lamp node), added in order."""
    acc = sockets[0]
    for i, s in enumerate(sockets[1:], 1):
        acc = vector_op(tree, role, "ADD", acc, s, (loc[0], loc[1] - 40 * i))
    return acc


def can_build(lamp_nodes, needs=NEEDS) -> bool:
    """Whether every lamp node is a group with the outputs the surface reads (a group from an
    older version has not)."""
    return bool(lamp_nodes) and all(n.bl_idname == "ShaderNodeGroup" and all(k in n.outputs for k in needs)
                                    for n in lamp_nodes)


def strip_cycles(tree) -> None:
    """Remove a previous Cycles surface."""
    for n in [n for n in tree.nodes if n.get(ROLE) == CYCLES_ROLE]:
        tree.nodes.remove(n)


def cycles_surface(tree, lamp_nodes, loc, world_ambient: bool):
    """Build the shadowed surface for Cycles from ``lamp_nodes`` (wired, in order; the first
    carries the ambient): ``Emission(A - r Aw) + Diffuse BSDF(r, N')``. Returns its shader socket.

    ``A`` is the material's ambient and ``Aw`` the same light on a white surface. Where the
    ambient is driven by the scene's plain world (``world_ambient``), Cycles lights the diffuse
    with ``r Aw`` in the open, so the emission's ``- r Aw`` leaves ``A`` there, and under an
    occluder the world's occlusion as Cycles traces it. Otherwise the ambient is the
    material's own, not the world's: the emission is ``A``. The caller strips a previous one
    (``strip_cycles``)."""
    x, y, role = loc[0], loc[1], CYCLES_ROLE
    first = lamp_nodes[0]
    radiance = lamp_sum(tree, [n.outputs["Radiance"] for n in lamp_nodes], role, (x - 700, y))
    direct = vector_op(tree, role, "SUBTRACT", radiance, first.outputs["AmbientLight"], (x - 550, y))
    light = lamp_sum(tree, [n.outputs["CyclesIrradiance"] for n in lamp_nodes], role, (x - 700, y - 200))
    ratio = vector_op(tree, role, "DIVIDE", direct, light, (x - 400, y - 100))  # 0 where the light is 0
    diffuse = new_node(tree, "ShaderNodeBsdfDiffuse", role, (x - 250, y - 200))
    tree.links.new(ratio, diffuse.inputs["Color"])
    tree.links.new(first.outputs["ShadingNormal"], diffuse.inputs["Normal"])
    ambient = first.outputs["AmbientLight"]
    if world_ambient:
        world = vector_op(tree, role, "MULTIPLY", ratio, first.outputs["AmbientWhite"], (x - 400, y + 100))
        ambient = vector_op(tree, role, "SUBTRACT", ambient, world, (x - 250, y + 100))
    emission = new_node(tree, "ShaderNodeEmission", role, (x - 250, y))
    tree.links.new(ambient, emission.inputs["Color"])
    emission.inputs["Strength"].default_value = 1.0
    add = new_node(tree, "ShaderNodeAddShader", role, (x - 100, y))
    tree.links.new(emission.outputs["Emission"], add.inputs[0])
    tree.links.new(diffuse.outputs["BSDF"], add.inputs[1])
    add.label = "Cycles: shadowed (Perturbed BRDF)"
    return add.outputs["Shader"]


def case(engine: str, lamps: int) -> str:
    """What a shadowed surface gives, in words, for a material wired to ``lamps`` lamps."""
    how = {"Cycles": "Cycles' own shadow rays, on the CPU and every GPU", "EEVEE": "EEVEE's shadow maps"}[engine]
    if lamps == 1:
        return f"{engine} shadows: exact (one lamp: its visibility from {how})"
    return (f"{engine} shadows: {lamps} lamps share one visibility: the diffuse exact, a highlight approximate "
            f"where one lamp's shadow falls in another's light ({how})")
