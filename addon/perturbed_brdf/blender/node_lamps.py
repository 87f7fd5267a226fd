"""The lamp and the tangent frame as nodes (``pb_lamp``, the frame of ``pb_shade``): the light's
direction and the scale on the lobes for each lamp type and radiometry, and the frame the
offset map tilts the normal in (the UV map's, or Blender's own on an unevenly scaled object).

``b`` is the tree's builder (``node_group._Builder``): its expression builder ``e``, the group's
inputs ``gi`` and ``choice``; these functions set what later stages read on it
(``eevee_scale``, ``frame_normal``)."""
from __future__ import annotations

import numpy as np

from ..core import lamps
from .node_expr import E
from .node_tree import is_

def lamp(b, geo):
    """``pb_lamp``: (L, the scale on the lobes) for the lamp type and radiometry."""
    e, gi = b.e, b.gi
    light = b.choice("LightType", "light_type")
    radio = b.choice("Radiometry", "radiometry")
    strength, pi = gi["Strength"], float(np.pi)
    kinds = [light] if isinstance(light, str) else list(lamps.LIGHT_TYPES)
    rads = [radio] if isinstance(radio, str) else list(lamps.RADIOMETRIES)
    e.stage("Lamp: direction, falloff, cone")
    positional = [k for k in kinds if k != "sun"]
    if positional:
        to = e.vsub(gi["LightVector"], geo.outputs["Position"])
        L_pos = e.normalize(to)
        d2 = e.dot(to, to)
        if "spot" in kinds or "area" in kinds:  # (EEVEE's shadow branch needs Blender's falloff)
            cos_e = e.dot(e.scale(L_pos, -1.0), e.normalize(gi["LightAxis"]))

    def scale(kind: str, rad: str):
        if kind == "sun":
            return e.div(strength, pi) if rad == "blender" else strength
        if rad == "paper":
            return e.mul(strength, 1.0 / pi if kind == "area" else 0.25 / pi)
        if kind == "area":
            return e.div(e.mul(strength, e.max(cos_e, 0.0)), e.mul(d2, pi * pi))
        out = e.div(strength, e.mul(d2, 4.0 * pi * pi))
        if kind == "spot":
            c = e.cos(e.mul(gi["SpotSize"], 0.5))
            width = e.mul(e.sub(1.0, c), gi["SpotBlend"])
            x = e.select(e.gt(width, 0.0), e.clamp01(e.div(e.sub(cos_e, c), width)), 1.0)
            mask = e.mul(e.gt(cos_e, c), e.mul(e.sub(3.0, e.mul(2.0, x)), e.mul(x, x)))
            out = e.mul(out, mask)
        return out

    def by_radiometry(kind: str):
        if isinstance(radio, str):
            return scale(kind, radio)
        return e.select(is_(e, radio, "Radiometry", "paper"), scale(kind, "paper"), scale(kind, "blender"))
    def by_kind(of):
        out = None
        for kind in kinds:
            s = of(kind)
            out = s if out is None else e.select(is_(e, light, "LightType", kind), s, out)
        return out
    # EEVEE lights its Diffuse BSDF by Blender's radiometry, whichever the material uses
    b.eevee_scale = by_kind(lambda kind: scale(kind, "blender")) if rads != ["blender"] else None
    if isinstance(light, str):
        L = e.normalize(gi["LightVector"]) if light == "sun" else L_pos
        return L, by_radiometry(light)
    L = e.vselect(is_(e, light, "LightType", "sun"), e.normalize(gi["LightVector"]), L_pos)
    return L, by_kind(by_radiometry)


def tangent_frame(b, geo, Nn):
    e, gi = b.e, b.gi
    scale = b.choice("ObjectScale", "object_scale")
    if scale is True:  # Blender's own frame (turned on back faces already): nothing else
        T, B, b.frame_normal = object_scale_frame(e)
        return T, B
    if b.spec is not None:  # Create Material always links the UV map's Tangent node
        T = e.normalize(gi["Tangent"])
    else:
        has_t = e.gt(e.length(gi["Tangent"]), 0.0)
        T = e.normalize(e.vselect(has_t, gi["Tangent"], geo.outputs["Tangent"]))
    nm = e.node("ShaderNodeNormalMap", "signed bitangent", space="TANGENT")
    e.set(nm.inputs["Color"], (0.5, 1.0, 0.5, 1.0))
    e.place(nm)
    derived = e.sub(1.0, e.mul(2.0, e.lt(e.dot(nm.outputs["Normal"], e.cross(Nn, T)), 0.0)))
    # On a back face the (SVM) Normal Map node gives the bitangent of the unflipped side, so
    # the sign comes out reversed there (verify-nodes checks the view from below).
    derived = e.mul(derived, e.sub(1.0, e.mul(2.0, geo.outputs["Backfacing"])))
    bsign = e.select(e.eq(gi["TangentSign"], 0.0), derived, gi["TangentSign"])
    B = e.scale(e.cross(Nn, T), bsign)
    # on a back face T and B turn, as the shader's (Blender's Normal Map node negates the
    # front side's normal there)
    turn = e.sub(1.0, e.mul(2.0, geo.outputs["Backfacing"]))
    T, B = e.scale(T, turn), e.scale(B, turn)
    if scale is not False:  # the generic group: either frame, by its ObjectScale input
        Ts, Bs, Ns = object_scale_frame(e)
        T, B = e.vselect(scale, Ts, T), e.vselect(scale, Bs, B)
        b.frame_normal = e.vselect(scale, Ns, Nn)
    return T, B


def object_scale_frame(e: E, uv_map: str = "") -> tuple:
    """(T', B', N'): the frame Blender's Normal Map node applies a tangent-space normal in, so that
    ``normalize(x T' + y B' + z N)`` is its normal on an unevenly scaled object too (in Cycles it
    works in object space, ``N' ~ M^-T (x To + y Bo + z No)``: ``core.brdf.object_frame``),
    measured with the node itself: its normal for (1, 0, 0), (0, 1, 0) and (0, 0, 1) gives each
    axis's direction, and for (1, 0, 1) and (0, 1, 1) the axis's length against N's (``d`` in
    the plane of the unit axis ``u`` and ``n``: ``|t| / |n| = (d.u - c d.n) / (d.n - c d.u)``,
    ``c = u.n``); N' is the node's own normal for (0, 0, 1). It follows the node whatever the
    engine does (EEVEE's node is a world frame: then T', B' are its unit T and B); the OSL
    backend gets the three through its Tangent, Bitangent and FrameNormal inputs."""
    def probe(x, y, z):
        nm = e.node("ShaderNodeNormalMap", f"Normal Map ({x:g}, {y:g}, {z:g})", space="TANGENT", uv_map=uv_map)
        e.set(nm.inputs["Color"], (0.5 + 0.5 * x, 0.5 + 0.5 * y, 0.5 + 0.5 * z, 1.0))
        e.place(nm)
        return nm.outputs["Normal"]
    n = probe(0, 0, 1)
    out = []
    for axis, both in (((1, 0, 0), (1, 0, 1)), ((0, 1, 0), (0, 1, 1))):
        u, d = probe(*axis), probe(*both)
        c, du, dn = e.dot(u, n), e.dot(d, u), e.dot(d, n)
        ratio = e.div(e.sub(du, e.mul(c, dn)), e.sub(dn, e.mul(c, du)))
        out.append(e.scale(u, ratio))
    return out[0], out[1], n
