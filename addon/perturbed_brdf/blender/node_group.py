"""The node-only material for EEVEE, Cycles SVM and GPUs: node trees built from the contract.

Two kinds of tree, from one builder:

* a **specialized** group per constant choice (``Spec``: method, sines, layout, lamp type,
  diffuse on or off): only the nodes that choice evaluates, no selector left to switch;
  what Create Material builds ("model only what a scene needs");
* the **generic** ``Perturbed BRDF`` group with the shader's sockets (selectors as integer
  inputs): every branch built and chosen with Mix nodes on ``selector == k``, for users who
  switch by hand. Cycles folds the unused branches away when the selectors are constants.

Each sine is built from the core's own table of that method (``sines.SINE_METHODS``), the
selector numbers and the offset map's channels come from ``core.contract`` (as the generated
OSL header does), and the BRDF stages mirror ``osl/perturbed_brdf.osl``.
``perturbed-brdf verify-nodes`` checks both kinds against the OSL shader pixel by pixel.
Differences from the shader, by necessity:

* the bitangent sign comes from a Normal Map node fed (0.5, 1, 0.5) (which returns Blender's
  own signed bitangent) instead of the UV's screen derivatives: nodes have no derivatives;
  the generic group keeps the ``UV`` input for the same interface, unused;
* the LUT is a 257 x 1 float image read with Closest interpolation (a texture is the GPU's
  table memory);
* an unconnected ``Tangent`` falls back to the Geometry node's tangent, not dPdu (generic group;
  a specialized tree expects the UV map's Tangent node, which Create Material links).
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace

import bpy
import numpy as np

from ..core import brdf, contract, lamps, sines
from . import runtime
from .node_expr import E

GROUP_NAME = "Perturbed BRDF"
PREFIX = "PB "
SPEC_KEY = "perturbed_brdf_spec"  # custom property on a specialized group: its Spec as JSON
_SEL = contract.SELECTORS


def _default(sock: str) -> int:
    return contract.value(sock, contract.DEFAULTS[sock])


# (name, socket type, default) in the OSL shader's order
INPUTS = (
    ("Method", "NodeSocketInt", _default("Method")), ("SineG", "NodeSocketInt", _default("SineG")),
    ("SineDg", "NodeSocketInt", _default("SineDg")), ("Layout", "NodeSocketInt", _default("Layout")),
    ("Filtered", "NodeSocketInt", _default("Filtered")),
    ("PerturbDiffuse", "NodeSocketInt", 1), ("IsotropicSign", "NodeSocketFloat", 1.0),
    ("OffsetMap", "NodeSocketColor", (1.0, 0.0, 1.0, 1.0)), ("OffsetMapAlpha", "NodeSocketFloat", 0.5),
    ("NormalMap", "NodeSocketColor", (0.5, 0.5, 1.0, 1.0)), ("UV", "NodeSocketVector", (0.0, 0.0, 0.0)),
    ("Tangent", "NodeSocketVector", (0.0, 0.0, 0.0)), ("TangentSign", "NodeSocketFloat", 0.0),
    ("LightType", "NodeSocketInt", _default("LightType")), ("LightVector", "NodeSocketVector", (0.0, 0.0, 1.0)),
    ("Radiometry", "NodeSocketInt", _default("Radiometry")),
    ("BumpCorrection", "NodeSocketInt", _default("BumpCorrection")), ("LightAxis", "NodeSocketVector", (0.0, 0.0, -1.0)),
    ("SpotSize", "NodeSocketFloat", 0.785398), ("SpotBlend", "NodeSocketFloat", 0.15),
    ("Shadows", "NodeSocketInt", 0), ("ObjectScale", "NodeSocketInt", 0),
    ("Bitangent", "NodeSocketVector", (0.0, 0.0, 0.0)), ("FrameNormal", "NodeSocketVector", (0.0, 0.0, 1.0)),
    ("LightColor", "NodeSocketColor", (1.0, 1.0, 1.0, 1.0)), ("Strength", "NodeSocketFloat", 1.0),
    ("DiffuseColor", "NodeSocketColor", (0.8, 0.8, 0.8, 1.0)), ("SpecularColor", "NodeSocketColor", (1.0, 1.0, 1.0, 1.0)),
    ("Exponent", "NodeSocketFloat", 50.0), ("Ambient", "NodeSocketFloat", 0.0),
    ("AmbientColor", "NodeSocketColor", (1.0, 1.0, 1.0, 1.0)),
)
OUTPUTS = (("Emission", "NodeSocketShader"), ("Radiance", "NodeSocketColor"), ("CosG", "NodeSocketFloat"),
           ("ShadingNormal", "NodeSocketVector"),
           # what EEVEE's shadow branch reads (``eevee_shadow``): the lamp's part of Radiance as
           # EEVEE lights its own BSDFs (no bump correction), a white Lambert surface's radiance on
           # the shading normal under the lamp, unshadowed, the material's ambient, and the
           # ambient a white surface receives
           ("Direct", "NodeSocketColor"), ("Irradiance", "NodeSocketColor"), ("AmbientLight", "NodeSocketColor"),
           ("AmbientWhite", "NodeSocketColor"),
           # what Cycles' shadowed surface reads (``shadowed_surface``): a white Diffuse BSDF's
           # light on the shading normal as this Blender's Cycles evaluates it (its bump
           # correction included), unshadowed
           ("CyclesIrradiance", "NodeSocketColor"))
#: Inputs that choose; a specialized group has none of them (its choice is built in).
SELECTOR_INPUTS = ("Method", "SineG", "SineDg", "Layout", "Filtered", "PerturbDiffuse", "LightType", "Radiometry",
                   "BumpCorrection", "ObjectScale")


@dataclass(frozen=True)
class Spec:
    """The constant choices a specialized tree is built for (core names)."""

    method: str = contract.DEFAULTS["Method"]
    sine_g: str = contract.DEFAULTS["SineG"]
    sine_dg: str = contract.DEFAULTS["SineDg"]
    layout: str = contract.DEFAULTS["Layout"]
    light_type: str = contract.DEFAULTS["LightType"]
    perturb_diffuse: bool = True
    #: classic only: the shading normal comes from Blender's Normal Map node (a ``Normal``
    #: input) instead of the tree's own frame: what a node-material user builds by hand.
    normal_node: bool = False
    radiometry: str = contract.DEFAULTS["Radiometry"]
    bump_correction: str = contract.DEFAULTS["BumpCorrection"]
    #: the object is scaled unevenly: the tangent frame as Blender's Normal Map node builds it
    object_scale: bool = False
    #: what the method knows of a filtered map (``brdf.FILTERED``)
    filtered: str = contract.DEFAULTS["Filtered"]

    def __post_init__(self):
        for sock, v in (("Method", self.method), ("SineG", self.sine_g), ("SineDg", self.sine_dg),
                        ("Layout", self.layout), ("LightType", self.light_type),
                        ("Radiometry", self.radiometry), ("BumpCorrection", self.bump_correction),
                        ("Filtered", self.filtered)):
            contract.value(sock, v)  # an unknown name is a ValueError here, not a broken tree

    @classmethod
    def from_sockets(cls, values: dict) -> "Spec":
        """The Spec of a shader node's selector values (``material.settings_to_sockets``)."""
        name = {sock: (lambda v, sock=sock: _SEL[sock][int(v)]) for sock in _SEL}
        return cls(name["Method"](values.get("Method", _default("Method"))),
                   name["SineG"](values.get("SineG", _default("SineG"))),
                   name["SineDg"](values.get("SineDg", _default("SineDg"))),
                   name["Layout"](values.get("Layout", _default("Layout"))),
                   name["LightType"](values.get("LightType", _default("LightType"))),
                   bool(values.get("PerturbDiffuse", 1)),
                   radiometry=name["Radiometry"](values.get("Radiometry", _default("Radiometry"))),
                   bump_correction=name["BumpCorrection"](values.get("BumpCorrection", _default("BumpCorrection"))),
                   object_scale=bool(values.get("ObjectScale", 0)),
                   filtered=name["Filtered"](values.get("Filtered", _default("Filtered"))))

    def canonical(self) -> "Spec":
        """The same tree under one name: choices the method does not use are reset."""
        s = self
        if s.method == "classic":
            # classic renormalizes anyway; the Normal Map node's normal has no length to read
            toksvig = s.filtered == "toksvig" and not s.normal_node
            s = Spec("classic", "exact", "exact", contract.DEFAULTS["Layout"], s.light_type, True,
                     s.normal_node, s.radiometry, s.bump_correction, s.object_scale and not s.normal_node,
                     "toksvig" if toksvig else "none")
        if s.radiometry == "paper":  # the paper's lamp has no bump correction
            s = replace(s, bump_correction=contract.DEFAULTS["BumpCorrection"])
        if s.method == "classic":
            return s
        s = replace(s, normal_node=False)
        if s.method == "exact":
            s = replace(s, sine_g="exact")
            if contract.layout_decode(s.layout).scaled:
                s = replace(s, sine_dg=brdf.SINE_DG_FROM_MAP)  # the map's product needs no sine
        return s

    def uses(self, name: str) -> bool:
        """Whether the tree reads the input ``name``."""
        classic = self.method == "classic"
        # nodes cannot trace shadow rays; they measure the ObjectScale frame themselves
        if name in SELECTOR_INPUTS or name in ("UV", "Shadows", "Bitangent", "FrameNormal"):
            return False
        if name in ("LightAxis", "SpotSize", "SpotBlend"):
            blender = self.radiometry == "blender"
            return blender and (self.light_type == "spot" or (name == "LightAxis" and self.light_type == "area"))
        if self.normal_node and classic:
            return name not in ("NormalMap", "Tangent", "TangentSign")
        if name == "NormalMap":
            return classic
        if name == "OffsetMap":
            return not classic
        if name == "OffsetMapAlpha":
            lay = contract.layout_decode(self.layout)
            return not classic and contract.ALPHA_CHANNEL in (lay.cos, lay.sin, *(lay.tilt or ()))
        if name == "IsotropicSign":
            return self.method == "isotropic"
        return True

    def group_name(self) -> str:
        s = self.canonical()
        if s.method == "classic":
            what = "classic, Normal Map node" if s.normal_node else "classic"
        else:
            what = f"{s.method} {s.sine_g}/{s.sine_dg} {s.layout}"
        lamp = s.light_type + ("" if s.radiometry == contract.DEFAULTS["Radiometry"] else f" ({s.radiometry})")
        if s.bump_correction != contract.DEFAULTS["BumpCorrection"] and s.radiometry != "paper":
            lamp += f", {s.bump_correction} bump correction"
        if s.filtered != "none":
            what += f", filtered: {s.filtered}"
        return (f"{GROUP_NAME} [{what}, {lamp}{'' if s.perturb_diffuse else ', flat diffuse'}"
                f"{', object scale' if s.object_scale else ''}]")


def _new_group(name: str, inputs, outputs) -> tuple[bpy.types.NodeTree, dict, dict]:
    old = bpy.data.node_groups.get(name)
    g = bpy.data.node_groups.new(name, "ShaderNodeTree")
    if old is not None:  # the materials that use the old group use the new one
        old.user_remap(g)
        bpy.data.node_groups.remove(old)
        g.name = name
    for n, t, *d in inputs:
        s = g.interface.new_socket(n, in_out="INPUT", socket_type=t)
        if d:
            s.default_value = d[0]
    for n, t in outputs:
        g.interface.new_socket(n, in_out="OUTPUT", socket_type=t)
    gi = g.nodes.new("NodeGroupInput")
    go = g.nodes.new("NodeGroupOutput")
    return g, gi.outputs, go.inputs


def _finish(g: bpy.types.NodeTree, e: E) -> None:
    gi = next(n for n in g.nodes if n.bl_idname == "NodeGroupInput")
    go = next(n for n in g.nodes if n.bl_idname == "NodeGroupOutput")
    gi.location = (-E.COL * 1.5, 0)
    go.location = ((max(e._col.values(), default=0) + 2) * E.COL, 0)


# ------------------------------------------------------------------------------- sines

def _lut_image(t: sines.Lut) -> bpy.types.Image:
    name = f"{PREFIX}sine LUT {t.samples}"
    img = bpy.data.images.get(name)
    vals = t.table(np.float32)
    if img is None or tuple(img.size) != (len(vals), 1):
        if img is not None:
            bpy.data.images.remove(img)
        img = bpy.data.images.new(name, len(vals), 1, alpha=False, float_buffer=True)
    px = np.zeros((len(vals), 4), np.float32)
    px[:, 0] = vals
    px[:, 3] = 1.0
    img.colorspace_settings.name = "Non-Color"
    img.pixels.foreach_set(px.ravel())
    img.pack()
    return img


def _sine_body(e: E, m: sines.SineMethod, a):
    """Nodes computing sin from the conditioned cosine ``a``, from the method's table."""
    t = m.table
    if isinstance(t, sines.PiecewiseCubic):
        x = a if t.variable == "c" else e.sub(1.0, a)
        k = list(t.coeffs[-1]) + [t.centres[-1]]
        for i in range(len(t.upper) - 1, -1, -1):  # first range with t <= upper wins
            inside = e.le(x, t.upper[i])
            row = list(t.coeffs[i]) + [t.centres[i]]
            k = [e.select(inside, r, kk) if not (isinstance(kk, float) and kk == r) else r
                 for r, kk in zip(row, k)]
        u = e.sub(x, k[4])
        return e.add(e.mul(e.add(e.mul(e.add(e.mul(k[0], u), k[1]), u), k[2]), u), k[3])
    if isinstance(t, sines.RangedSeed):
        s = e.mul(e.sub(1.0, a), e.add(1.0, a))
        c0, c1 = t.seeds[0]
        for i, lower in enumerate(t.lower):  # ranges ascending: the last s >= lower wins
            above = e.ge(s, lower)
            c0, c1 = e.select(above, t.seeds[i + 1][0], c0), e.select(above, t.seeds[i + 1][1], c1)
        x = e.add(c0, e.mul(c1, s))
        if t.iteration == "heron":
            for _ in range(t.steps):
                x = e.mul(e.add(x, e.div(s, x)), 0.5)
            return x
        h = e.mul(0.5, s)
        for _ in range(t.steps):
            x = e.mul(x, e.sub(1.5, e.mul(h, e.mul(x, x))))
        return e.mul(s, x)
    if isinstance(t, sines.Lut):
        img = _lut_image(t)
        x = e.mul(a, float(t.samples - 1))
        i = e.floor(x)
        f = e.sub(x, i)
        n = len(t.table())
        reads = []
        for k in (0.0, 1.0):
            u = e.div(e.add(i, k + 0.5), float(n))
            tex = e.node("ShaderNodeTexImage", f"LUT[i + {int(k)}]", interpolation="Closest", extension="EXTEND")
            tex.image = img
            e.set(tex.inputs["Vector"], e.vec(u, 0.5, 0.0))
            e.place(tex)
            reads.append(e.xyz(tex.outputs["Color"])[0])
        t0, t1 = reads
        return e.add(t0, e.mul(f, e.sub(t1, t0)))
    if m.name == "exact":
        return e.sqrt(e.mul(e.sub(1.0, a), e.add(1.0, a)))
    if m.name == "heron4":
        s = e.mul(e.sub(1.0, a), e.add(1.0, a))
        x1 = e.add(0.125, e.mul(2.0, s))
        x1sq = e.mul(x1, x1)
        r1 = e.add(x1sq, s)
        r2 = e.mul(x1sq, s)
        r1sq = e.mul(r1, r1)
        r3 = e.add(r1sq, e.mul(4.0, r2))
        num = e.add(e.mul(e.mul(r3, r3), 0.125), e.mul(e.mul(2.0, r2), r1sq))
        return e.div(num, e.mul(e.mul(x1, r1), r3))
    raise ValueError(f"sine method {m.name!r} has no node form")


def sine_group(m: sines.SineMethod) -> bpy.types.NodeTree:
    g, gi, go = _new_group(f"{PREFIX}sine {m.name}", [("A", "NodeSocketFloat", 0.0)], [("Sine", "NodeSocketFloat")])
    e = E(g)
    go["Sine"].default_value = 0.0
    e.set(go["Sine"], _sine_body(e, m, gi["A"]))
    _finish(g, e)
    g.description = f"{m.name} ({m.source}): {m.summary}. Input A = min(|cos|, 1)."
    return g


def sine_switch_group(members: dict) -> bpy.types.NodeTree:
    """sin(arccos(|c|)) by method index, like ``pb_sin_from_cos``."""
    g, gi, go = _new_group(f"{PREFIX}sine", [("Cos", "NodeSocketFloat", 1.0), ("Method", "NodeSocketInt", _default("SineG"))],
                           [("Sine", "NodeSocketFloat")])
    e = E(g)
    a = e.min(e.abs(gi["Cos"]), 1.0)
    out = None
    for m in sines.SINE_METHODS:
        v = e.group(members[m.name], m.name, A=a).outputs["Sine"]
        out = v if out is None else e.select(e.eq(gi["Method"], contract.value("SineG", m.name)), v, out)
    e.set(go["Sine"], out)
    _finish(g, e)
    return g


def _is(e: E, sock, selector: str, name: str):
    """1 where the selector input ``sock`` holds ``name``."""
    return e.eq(sock, contract.value(selector, name))


def _perturb(e: E, method, cos_a, A, T, B, cos_dg, sin_dg, dx, dy, sine_g, iso_sign, sine_of):
    """``pb_perturb``: the effective cosine between the perturbed normal and A (H or L).

    ``method`` and ``sine_g`` are core names (a specialized tree: only that method's nodes)
    or selector sockets (the generic group: every method, chosen by Mix nodes).
    ``sin_dg`` may be the number 1.0 (a scaled layout's exact method: no multiplication).
    """
    d_dot_a = e.add(e.mul(dx, e.dot(A, T)), e.mul(dy, e.dot(A, B)))

    def exact():
        term = d_dot_a if isinstance(sin_dg, float) and sin_dg == 1.0 else e.mul(sin_dg, d_dot_a)
        return e.add(e.mul(cos_a, cos_dg), term)

    def angle(sign):
        sin_a = sine_of(cos_a, sine_g)
        return e.add(e.mul(cos_a, cos_dg), e.mul(e.mul(sign, sin_a), sin_dg))

    def signed():
        return e.sub(1.0, e.mul(2.0, e.lt(d_dot_a, 0.0)))
    if isinstance(method, str):
        if method == "exact":
            return exact()
        return angle(signed() if method == "signed" else iso_sign)
    sign = e.select(_is(e, method, "Method", "signed"), signed(), iso_sign)
    return e.select(_is(e, method, "Method", "exact"), exact(), angle(sign))


def perturb_group(sine: bpy.types.NodeTree) -> bpy.types.NodeTree:
    """``pb_perturb`` with every method, for the generic group."""
    ins = [("Method", "NodeSocketInt", _default("Method")), ("CosA", "NodeSocketFloat", 1.0), ("A", "NodeSocketVector"),
           ("T", "NodeSocketVector"), ("B", "NodeSocketVector"), ("CosDg", "NodeSocketFloat", 1.0),
           ("SinDg", "NodeSocketFloat", 0.0), ("Dx", "NodeSocketFloat", 1.0), ("Dy", "NodeSocketFloat", 0.0),
           ("SineG", "NodeSocketInt", _default("SineG")), ("IsoSign", "NodeSocketFloat", 1.0)]
    g, gi, go = _new_group(f"{PREFIX}perturb", ins, [("Cos", "NodeSocketFloat")])
    e = E(g)

    def sine_of(c, method):
        return e.group(sine, "sin a", Cos=c, Method=method).outputs["Sine"]
    e.set(go["Cos"], _perturb(e, gi["Method"], gi["CosA"], gi["A"], gi["T"], gi["B"], gi["CosDg"],
                              gi["SinDg"], gi["Dx"], gi["Dy"], gi["SineG"], gi["IsoSign"], sine_of))
    _finish(g, e)
    return g


# ------------------------------------------------------------------------------- the BRDF

def _decode(e: E, lay: contract.LayoutDecode, rgb, alpha, exact_sine, want_sin: bool = True):
    """``pb_decode_offset`` for one layout: (cos dg, sin dg as the map gives it, dx, dy);
    without ``want_sin`` no node computes the sine (None in its place)."""
    def ch(i):
        return alpha if i == contract.ALPHA_CHANNEL else rgb[i]
    cos_dg = e.clamp(ch(lay.cos), -1.0, 1.0)
    if lay.tilt is None:
        dx, dy = 1.0, 0.0
    else:
        dx, dy = (e.sub(e.mul(2.0, ch(i)), 1.0) for i in lay.tilt)
    if lay.scaled:
        return cos_dg, e.sqrt(e.add(e.mul(dx, dx), e.mul(dy, dy))) if want_sin else None, dx, dy
    if lay.tilt is not None:
        length = e.max(e.sqrt(e.add(e.mul(dx, dx), e.mul(dy, dy))), 1e-12)
        dx, dy = e.div(dx, length), e.div(dy, length)
    if not want_sin:
        return cos_dg, None, dx, dy
    return cos_dg, (ch(lay.sin) if lay.sin is not None else exact_sine(e.abs(cos_dg))), dx, dy


class _Builder:
    """The BRDF's stages into one tree, for a Spec (constants) or generic (selector inputs)."""

    def __init__(self, g, gi, go, spec: Spec | None, members=None, switch=None, perturb=None):
        self.e, self.gi, self.go, self.spec = E(g), gi, go, spec
        self.classic_len = self.offset_len = 1.0  # filtered normals' lengths (Toksvig)
        self.members, self.switch, self.perturb = members, switch, perturb

    def choice(self, selector: str, field: str):
        """The core name (specialized) or the selector input (generic)."""
        return getattr(self.spec, field) if self.spec else self.gi[selector]

    def sine(self, c, method):
        """sin(arccos(|c|)) by the named method (inline) or the selector (the switch group)."""
        e = self.e
        if isinstance(method, str):
            m = next(x for x in sines.SINE_METHODS if x.name == method)
            a = e.min(e.abs(c), 1.0)
            if self.members:
                return e.group(self.members[method], method, A=a).outputs["Sine"]
            return _sine_body(e, m, a)
        return e.group(self.switch, "sin", Cos=c, Method=method).outputs["Sine"]

    def exact_sine(self, a):
        if self.members:
            return self.e.group(self.members["exact"], "exact sin dg", A=a).outputs["Sine"]
        return _sine_body(self.e, sines.SINE_METHODS[sines.SINE_NAMES.index("exact")], a)

    def build(self):
        e, gi, spec = self.e, self.gi, self.spec
        method = self.choice("Method", "method")
        classic_only = spec is not None and spec.method == "classic"

        e.stage("Frame: normal, tangent, bitangent sign, light, view")
        geo = e.node("ShaderNodeNewGeometry")
        e.place(geo)
        Nn = e.normalize(geo.outputs["Normal"])
        self.frame_normal = Nn  # the frame's normal: Blender's own under ObjectScale
        if spec is not None and spec.normal_node and classic_only:
            T = B = None
        else:
            T, B = self._tangent_frame(geo, Nn)
        L, self.lamp_scale = self._lamp(geo)
        V = e.normalize(geo.outputs["Incoming"])
        H = e.normalize(e.vadd(L, V))
        lit = e.gt(e.dot(Nn, L), 0.0)

        cg_classic = cq_classic = Np = None
        if T is None:
            e.stage("Classic normal mapping: the normal from Blender's Normal Map node")
            Np = e.normalize(gi["Normal"])
            cg_classic, cq_classic = e.dot(Np, H), e.dot(Np, L)
        elif spec is None or classic_only:
            e.stage("Classic normal mapping (the reference)")
            c = e.scale(e.vsub(gi["NormalMap"], (0.5, 0.5, 0.5)), 2.0)
            filtered = self.choice("Filtered", "filtered")
            if filtered != "none":  # Toksvig: the filtered normal's length (generic: always built)
                self.classic_len = e.length(c)
            cx, cy, cz = e.xyz(c)
            Np = e.normalize(e.vadd(e.vadd(e.scale(T, cx), e.scale(B, cy)), e.scale(self.frame_normal, cz)))
            cg_classic, cq_classic = e.dot(Np, H), e.dot(Np, L)
        self._lit(Nn, T, B, L, H, lit, method, classic_only, cg_classic, cq_classic, Np)

    def _lamp(self, geo):
        """``pb_lamp``: (L, the scale on the lobes) for the lamp type and radiometry."""
        e, gi = self.e, self.gi
        light = self.choice("LightType", "light_type")
        radio = self.choice("Radiometry", "radiometry")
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
            return e.select(_is(e, radio, "Radiometry", "paper"), scale(kind, "paper"), scale(kind, "blender"))
        def by_kind(of):
            out = None
            for kind in kinds:
                s = of(kind)
                out = s if out is None else e.select(_is(e, light, "LightType", kind), s, out)
            return out
        # EEVEE lights its Diffuse BSDF by Blender's radiometry, whichever the material uses
        self.eevee_scale = by_kind(lambda kind: scale(kind, "blender")) if rads != ["blender"] else None
        if isinstance(light, str):
            L = e.normalize(gi["LightVector"]) if light == "sun" else L_pos
            return L, by_radiometry(light)
        L = e.vselect(_is(e, light, "LightType", "sun"), e.normalize(gi["LightVector"]), L_pos)
        return L, by_kind(by_radiometry)

    def _tangent_frame(self, geo, Nn):
        e, gi = self.e, self.gi
        scale = self.choice("ObjectScale", "object_scale")
        if scale is True:  # Blender's own frame (turned on back faces already): nothing else
            T, B, self.frame_normal = object_scale_frame(e)
            return T, B
        if self.spec is not None:  # Create Material always links the UV map's Tangent node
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
            self.frame_normal = e.vselect(scale, Ns, Nn)
        return T, B

    def _lit(self, Nn, T, B, L, H, lit, method, classic_only, cg_classic, cq_classic, Np):
        e, gi, go, spec = self.e, self.gi, self.go, self.spec
        if classic_only:
            cg, cq, normal = cg_classic, cq_classic, Np
            cos_np = e.dot(Nn, Np)
        else:
            cg, cq, normal = self._perturbed(method, Nn, T, B, L, H)
            cos_np = self.cos_np
            if spec is None:
                classic = _is(e, gi["Method"], "Method", "classic")
                cg, cq = e.select(classic, cg_classic, cg), e.select(classic, cq_classic, cq)
                normal = e.vselect(classic, Np, normal)
                cos_np = e.select(classic, e.dot(Nn, Np), cos_np)

        e.stage("Lighting: Blinn-Phong + Lambert + ambient")
        n_eff, spec_scale = self._toksvig(method, classic_only)
        spec_lobe = e.mul(lit, e.pow(e.clamp01(cg), n_eff))
        if spec_scale is not None:
            spec_lobe = e.mul(spec_lobe, spec_scale)
        diff = uncorrected = e.mul(lit, e.clamp01(cq))
        radio = self.choice("Radiometry", "radiometry")
        bump = self.choice("BumpCorrection", "bump_correction")
        if radio != "paper" and bump != "none":  # Lambert as Cycles evaluates it with a shading normal
            g = self._bump_shadowing(bump, e.dot(Nn, L), cos_np, cq)
            diff = e.mul(diff, g if radio == "blender" else e.select(_is(e, radio, "Radiometry", "blender"), g, 1.0))
        kd = gi["DiffuseColor"]
        light = e.scale(gi["LightColor"], self.lamp_scale)

        def direct_of(d):
            return e.vmul(light, e.vadd(e.scale(kd, d), e.scale(gi["SpecularColor"], spec_lobe)))
        direct = direct_of(diff)
        ambient = e.scale(e.vmul(kd, gi["AmbientColor"]), gi["Ambient"])
        rad = e.vadd(ambient, direct)
        # EEVEE corrects no Lambert lobe under a shading normal (measured on 4.2 to 5.0: Cycles'
        # Chiang correction puts the node material 4.4 % p99 off EEVEE's Diffuse BSDF, none 0.2 %)
        e.set(go["Direct"], direct if diff is uncorrected else direct_of(uncorrected))
        e.set(go["AmbientLight"], ambient)
        eevee_light = light if self.eevee_scale is None else e.scale(gi["LightColor"], self.eevee_scale)
        cos_l = e.clamp01(e.dot(normal, L))
        e.set(go["Irradiance"], e.scale(eevee_light, e.mul(lit, cos_l)))
        # Cycles corrects its own Diffuse BSDF by its own rule, whatever the material chose
        g = self._bump_shadowing(runtime.bump_correction(), e.dot(Nn, L), e.dot(Nn, normal), cos_l)
        e.set(go["CyclesIrradiance"], e.scale(eevee_light, e.mul(e.mul(lit, cos_l), g)))
        e.set(go["AmbientWhite"], e.scale(gi["AmbientColor"], gi["Ambient"]))
        em = e.node("ShaderNodeEmission")
        e.set(em.inputs["Color"], rad)
        e.set(em.inputs["Strength"], 1.0)
        e.place(em)
        e.set(go["Emission"], em.outputs["Emission"])
        e.set(go["Radiance"], rad)
        e.set(go["CosG"], cg)
        e.set(go["ShadingNormal"], normal)

    def _toksvig(self, method, classic_only):
        """(the exponent, the specular's scale or None): Toksvig's from the filtered normal's
        length where ``Filtered`` asks (``brdf.toksvig``), else the Exponent as it is."""
        e, gi = self.e, self.gi
        filtered = self.choice("Filtered", "filtered")
        if filtered in ("none", "renormalize"):
            return gi["Exponent"], None
        if classic_only:
            length = self.classic_len
        elif self.spec is not None or isinstance(self.classic_len, float):
            length = self.offset_len
        else:  # the generic group: classic's length or the offset's, by Method
            length = e.select(_is(e, method, "Method", "classic"), self.classic_len, self.offset_len)
        if isinstance(length, float):
            return gi["Exponent"], None
        n = gi["Exponent"]
        m = e.min(length, 1.0)
        n_eff = e.mul(e.div(m, e.add(m, e.mul(n, e.sub(1.0, m)))), n)
        scale = e.div(e.add(1.0, n_eff), e.add(1.0, n))
        if filtered != "toksvig":  # the selector
            is_t = _is(e, filtered, "Filtered", "toksvig")
            return e.select(is_t, n_eff, n), e.select(is_t, scale, 1.0)
        return n_eff, scale

    def _bump_shadowing(self, kind, cos_nl, cos_np, cos_pl):
        """``pb_bump_shadowing`` (core.lamps.bump_shadowing) for a named kind or the selector.
        The edge cases need no branch here: a2 = 0 gives 1, and cos i = 0 is unlit anyway."""
        e = self.e
        if isinstance(cos_np, float) and cos_np == 1.0:
            return 1.0

        def ggx():
            cos_i, cos_d = e.abs(cos_nl), e.abs(cos_np)
            a2 = e.clamp01(e.mul(e.sub(e.div(1.0, e.mul(cos_d, cos_d)), 1.0), 0.125))
            ci2 = e.mul(cos_i, cos_i)
            tan2 = e.div(e.sub(1.0, ci2), ci2)
            return e.div(2.0, e.add(1.0, e.sqrt(e.add(1.0, e.mul(a2, tan2)))))

        def chiang():
            g = e.clamp01(e.div(cos_nl, e.mul(cos_pl, cos_np)))  # 0 / 0 is 0 in a Math node
            g2 = e.mul(g, g)
            return e.sub(e.add(g, g2), e.mul(g2, g))
        if isinstance(kind, str):
            return ggx() if kind == "ggx" else chiang()
        out = e.select(_is(e, kind, "BumpCorrection", "chiang"), chiang(), 1.0)
        return e.select(_is(e, kind, "BumpCorrection", "ggx"), ggx(), out)

    def _perturbed(self, method, Nn, T, B, L, H):
        e, gi, spec = self.e, self.gi, self.spec
        e.stage("Offset map: cos dg, sin dg, tilt")
        r, gch, bch = e.xyz(gi["OffsetMap"])
        alpha = gi["OffsetMapAlpha"] if spec is None or spec.uses("OffsetMapAlpha") else None
        if spec is not None:
            lay = contract.layout_decode(spec.layout)
            from_map = spec.sine_dg == brdf.SINE_DG_FROM_MAP
            # the map's sine is needed when sin dg is read from it (or the scaled layout's
            # non-exact methods, which need sin dg itself)
            want = from_map and not (lay.scaled and spec.method == "exact")
            cos_dg, sin_map, dx, dy = _decode(e, lay, (r, gch, bch), alpha, self.exact_sine, want)
            scaled = 1.0 if lay.scaled else 0.0
        else:
            parts = None
            for lay in contract.layouts():
                d = _decode(e, lay, (r, gch, bch), alpha, self.exact_sine) + (1.0 if lay.scaled else 0.0,)
                if parts is None:
                    parts = list(d)
                    continue
                here = _is(e, gi["Layout"], "Layout", lay.name)
                parts = [e.select(here, new, old) for new, old in zip(d, parts)]
            cos_dg, sin_map, dx, dy, scaled = parts
        sine_dg = self.choice("SineDg", "sine_dg")
        if isinstance(sine_dg, str):
            sin_dg = sin_map if sine_dg == brdf.SINE_DG_FROM_MAP else self.sine(cos_dg, sine_dg)
        else:
            approx = self.sine(cos_dg, sine_dg)
            sin_dg = e.select(_is(e, sine_dg, "SineDg", brdf.SINE_DG_FROM_MAP), sin_map, approx)
        # a scaled layout's (dx, dy) already holds sin dg d: exact multiplies by nothing
        if isinstance(scaled, float):
            sin_exact = 1.0 if scaled else sin_dg
        else:
            sin_exact = e.select(scaled, 1.0, sin_dg)
        if isinstance(method, str):
            sin_used = sin_exact if method == "exact" else sin_dg
        else:
            sin_used = e.select(_is(e, method, "Method", "exact"), sin_exact, sin_dg)

        e.stage("Perturbed angles: g (with H) and q (with L)")
        sine_g = self.choice("SineG", "sine_g")
        iso = gi["IsotropicSign"] if spec is None or spec.uses("IsotropicSign") else 1.0
        args = dict(T=T, B=B, CosDg=cos_dg, SinDg=sin_used, Dx=dx, Dy=dy, SineG=sine_g, IsoSign=iso)

        def perturbed(cos_a, A):
            if spec is None:
                return e.group(self.perturb, "g" if A is H else "q", Method=method, CosA=cos_a, A=A,
                               **args).outputs["Cos"]
            return _perturb(e, method, cos_a, A, T, B, cos_dg, sin_used, dx, dy, sine_g, iso, self.sine)
        tilt = e.vadd(e.scale(T, dx), e.scale(B, dy))
        if not (isinstance(sin_exact, float) and sin_exact == 1.0):  # a scaled tilt is sin dg d already
            tilt = e.scale(tilt, sin_exact)
        Nf = self.frame_normal
        n_raw = e.vadd(e.scale(Nf, cos_dg), tilt)
        normal = e.normalize(n_raw)
        # an unevenly scaled frame is not orthonormal: N' is no longer of unit length
        scale = self.choice("ObjectScale", "object_scale")
        filtered = self.choice("Filtered", "filtered")
        inv = None
        if filtered != "none":  # a filtered map: |m| in the tangent frame, ``brdf.shade``
            s_t = sin_exact  # as n_raw: 1 where the layout's tilt is sin dg d already
            tx, ty = (dx, dy) if isinstance(s_t, float) and s_t == 1.0 else (e.mul(s_t, dx), e.mul(s_t, dy))
            self.offset_len = e.sqrt(e.add(e.mul(cos_dg, cos_dg), e.add(e.mul(tx, tx), e.mul(ty, ty))))
            inv = e.div(1.0, self.offset_len)
            if not isinstance(filtered, str):
                inv = e.select(_is(e, filtered, "Filtered", "none"), 1.0, inv)
        if scale is not False:
            by_frame = e.div(1.0, e.length(n_raw))
            inv = by_frame if scale is True else e.select(scale, by_frame, 1.0 if inv is None else inv)

        def unit(c):
            return c if inv is None else e.mul(c, inv)
        cg = unit(perturbed(e.dot(Nf, H), H))
        cq0 = e.dot(Nf, L)
        diffuse = self.choice("PerturbDiffuse", "perturb_diffuse")
        # N . N' for the diffuse lobe's bump correction: cos dg, but for a scaled (skew) frame
        cos_np = cos_dg if inv is None else e.mul(e.dot(Nn, n_raw), inv)
        if diffuse is True:
            cq = unit(perturbed(cq0, L))
        elif diffuse is False:
            cq, cos_np = cq0, 1.0
        else:
            cq, cos_np = e.select(diffuse, unit(perturbed(cq0, L)), cq0), e.select(diffuse, cos_np, 1.0)
        self.cos_np = cos_np  # N . N' for the diffuse lobe's bump correction
        return cg, cq, normal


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


def _sub_groups():
    members = {m.name: sine_group(m) for m in sines.SINE_METHODS}
    switch = sine_switch_group(members)
    return members, switch, perturb_group(switch)


def build() -> bpy.types.NodeTree:
    """(Re)build the generic ``Perturbed BRDF`` group and its sub-groups; returns the group."""
    members, switch, perturb = _sub_groups()
    g, gi, go = _new_group(GROUP_NAME, INPUTS, OUTPUTS)
    g.description = "Blinn-Phong with the BRDF angle perturbed (Romaniuk & Romaniuk 2014), or classic normal mapping"
    b = _Builder(g, gi, go, None, members, switch, perturb)
    b.build()
    _finish(g, b.e)
    _layout_frames(g)
    return g


def build_specialized(spec: Spec) -> bpy.types.NodeTree:
    """(Re)build the group for one constant choice: only the nodes that choice evaluates."""
    spec = spec.canonical()
    inputs = ([("Normal", "NodeSocketVector", (0.0, 0.0, 1.0))] if spec.normal_node else []) + \
        [i for i in INPUTS if spec.uses(i[0])]
    g, gi, go = _new_group(spec.group_name(), inputs, OUTPUTS)
    g.description = (f"Perturbed BRDF built for {spec.method}"
                     + ("" if spec.method == "classic" else f", sin g {spec.sine_g}, sin dg {spec.sine_dg}, "
                                                           f"layout {spec.layout}")
                     + f", {spec.light_type} lamp; rebuild (Create Material) to change the choice")
    g[SPEC_KEY] = json.dumps(asdict(spec))
    b = _Builder(g, gi, go, spec)
    b.build()
    _finish(g, b.e)
    _layout_frames(g)
    return g


def spec_of(tree: bpy.types.NodeTree) -> Spec | None:
    """The Spec a specialized group was built for (None for the generic group or others)."""
    raw = tree.get(SPEC_KEY) if tree is not None else None
    return Spec(**json.loads(raw)) if raw else None


def node_count(tree: bpy.types.NodeTree) -> int:
    """Nodes a render evaluates at most: the tree's, with each group instance's counted in."""
    n = 0
    for node in tree.nodes:
        if node.bl_idname == "ShaderNodeGroup" and node.node_tree is not None:
            n += node_count(node.node_tree)
        elif node.bl_idname not in ("NodeFrame", "NodeGroupInput", "NodeGroupOutput", "NodeReroute"):
            n += 1
    return n


def _layout_frames(g: bpy.types.NodeTree) -> None:
    """Stack the frames' contents vertically so stages read top to bottom."""
    frames = [n for n in g.nodes if n.bl_idname == "NodeFrame"]
    y = 0.0
    for f in frames:
        kids = [n for n in g.nodes if n.parent == f]
        if not kids:
            continue
        top = max(n.location[1] for n in kids)
        bottom = min(n.location[1] for n in kids)
        for n in kids:
            n.location = (n.location[0], n.location[1] - top + y)
        y -= (top - bottom) + 400.0


def get(spec: Spec | None = None) -> bpy.types.NodeTree:
    """The generic group (``spec`` None) or the one specialized for ``spec``, built once per file."""
    if spec is None:
        found = bpy.data.node_groups.get(GROUP_NAME)
        return found if _current(found) else build()
    found = bpy.data.node_groups.get(spec.canonical().group_name())
    return found if _current(found) and spec_of(found) == spec.canonical() else build_specialized(spec)


def _current(tree) -> bool:
    """Whether a group found in the file has every output this version builds (a file saved
    by an older version lacks EEVEE's shadow outputs: the group is built again)."""
    return tree is not None and {s.name for s in tree.interface.items_tree
                                 if getattr(s, "in_out", "") == "OUTPUT"} >= {n for n, _ in OUTPUTS}


def refresh(node) -> None:
    """Rebuild the group of ``node`` (a Perturbed BRDF group node) where an older version built
    it without every output this one reads; every material using it gets the new one."""
    tree = node.node_tree
    if tree is not None and not _current(tree) and (spec_of(tree) is not None or tree.name == GROUP_NAME):
        node.node_tree = get(spec_of(tree))
