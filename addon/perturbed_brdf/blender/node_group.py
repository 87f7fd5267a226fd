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

Each stage has its module: ``node_spec`` (the sockets and ``Spec``, bpy-free), ``node_tree``
(a group's plumbing), ``node_sines``, ``node_lamps`` (the lamp and the tangent frame) and
``node_lobes`` (the offset map, the perturbed cosines, Toksvig, the bump correction); this one
assembles them into a tree and writes its outputs (``_Builder``).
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
from dataclasses import asdict

import bpy

from ..core import sines
from . import node_lamps, node_lobes, runtime
from .node_expr import E
from .node_lobes import perturb_group
from .node_sines import sine_body, sine_group, sine_switch_group
from .node_spec import GROUP_NAME, INPUTS, OUTPUTS, SELECTOR_INPUTS, SPEC_KEY, Spec  # noqa: F401 - the group's names
from .node_tree import finish, is_, layout_frames, new_group, node_count  # noqa: F401 - node_count: its old home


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
            if self.members:
                return e.group(self.members[method], method, A=e.min(e.abs(c), 1.0)).outputs["Sine"]
            if m.name == "exact":
                # sqrt((1 - c) c + (1 - c)) needs neither |c| nor min(|c|, 1): beyond 1 it is the
                # square root of a negative number, 0 in a Math node as the core's at |c| = 1, and
                # 1 - c^2 within 1e-7, and two float32 ulps for c >= 0 (tests/test_sines.py)
                return sine_body(e, m, c)
            return sine_body(e, m, e.min(e.abs(c), 1.0))
        return e.group(self.switch, "sin", Cos=c, Method=method).outputs["Sine"]

    def exact_sine(self, a):
        if self.members:
            return self.e.group(self.members["exact"], "exact sin dg", A=a).outputs["Sine"]
        return sine_body(self.e, sines.SINE_METHODS[sines.SINE_NAMES.index("exact")], a)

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
            T, B = node_lamps.tangent_frame(self, geo, Nn)
        L, self.lamp_scale = node_lamps.lamp(self, geo)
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
            c = e.vmuladd(gi["NormalMap"], (2.0, 2.0, 2.0), (-1.0, -1.0, -1.0))  # 2 c - 1, one node
            filtered = self.choice("Filtered", "filtered")
            if filtered != "none":  # Toksvig: the filtered normal's length (generic: always built)
                self.classic_len = e.length(c)
            cx, cy, cz = e.xyz(c)
            Np = e.normalize(e.vadd(e.vadd(e.scale(T, cx), e.scale(B, cy)), e.scale(self.frame_normal, cz)))
            cg_classic, cq_classic = e.dot(Np, H), e.dot(Np, L)
        self._lit(Nn, T, B, L, H, lit, method, classic_only, cg_classic, cq_classic, Np)

    def _lit(self, Nn, T, B, L, H, lit, method, classic_only, cg_classic, cq_classic, Np):
        e, gi, go, spec = self.e, self.gi, self.go, self.spec
        if classic_only:
            cg, cq, normal = cg_classic, cq_classic, Np
            cos_np = e.dot(Nn, Np)
        else:
            cg, cq, normal = node_lobes.perturbed(self, method, Nn, T, B, L, H)
            cos_np = self.cos_np
            if spec is None:
                classic = is_(e, gi["Method"], "Method", "classic")
                cg, cq = e.select(classic, cg_classic, cg), e.select(classic, cq_classic, cq)
                normal = e.vselect(classic, Np, normal)
                cos_np = e.select(classic, e.dot(Nn, Np), cos_np)

        e.stage("Lighting: Blinn-Phong + Lambert + ambient")
        n_eff, spec_scale = node_lobes.toksvig(self, method, classic_only)
        spec_lobe = e.mul(lit, e.pow(e.clamp01(cg), n_eff))
        if spec_scale is not None:
            spec_lobe = e.mul(spec_lobe, spec_scale)
        diff = uncorrected = e.mul(lit, e.clamp01(cq))
        radio = self.choice("Radiometry", "radiometry")
        bump = self.choice("BumpCorrection", "bump_correction")
        if radio != "paper" and bump != "none":  # Lambert as Cycles evaluates it with a shading normal
            g = node_lobes.bump_shadowing(e, bump, e.dot(Nn, L), cos_np, cq)
            diff = e.mul(diff, g if radio == "blender" else e.select(is_(e, radio, "Radiometry", "blender"), g, 1.0))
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
        g = node_lobes.bump_shadowing(e, runtime.bump_correction(), e.dot(Nn, L), e.dot(Nn, normal), cos_l)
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


def _sub_groups():
    members = {m.name: sine_group(m) for m in sines.SINE_METHODS}
    switch = sine_switch_group(members)
    return members, switch, perturb_group(switch)


def build() -> bpy.types.NodeTree:
    """(Re)build the generic ``Perturbed BRDF`` group and its sub-groups; returns the group."""
    members, switch, perturb = _sub_groups()
    g, gi, go = new_group(GROUP_NAME, INPUTS, OUTPUTS)
    g.description = "Blinn-Phong with the BRDF angle perturbed (Romaniuk & Romaniuk 2014), or classic normal mapping"
    b = _Builder(g, gi, go, None, members, switch, perturb)
    b.build()
    finish(g, b.e)
    layout_frames(g)
    return g


def build_specialized(spec: Spec) -> bpy.types.NodeTree:
    """(Re)build the group for one constant choice: only the nodes that choice evaluates."""
    spec = spec.canonical()
    inputs = ([("Normal", "NodeSocketVector", (0.0, 0.0, 1.0))] if spec.normal_node else []) + \
        [i for i in INPUTS if spec.uses(i[0])]
    g, gi, go = new_group(spec.group_name(), inputs, OUTPUTS)
    g.description = (f"Perturbed BRDF built for {spec.method}"
                     + ("" if spec.method == "classic" else f", sin g {spec.sine_g}, sin dg {spec.sine_dg}, "
                                                           f"layout {spec.layout}")
                     + f", {spec.light_type} lamp; rebuild (Create Material) to change the choice")
    g[SPEC_KEY] = json.dumps(asdict(spec))
    b = _Builder(g, gi, go, spec)
    b.build()
    finish(g, b.e)
    layout_frames(g)
    return g


def spec_of(tree: bpy.types.NodeTree) -> Spec | None:
    """The Spec a specialized group was built for (None for the generic group or others)."""
    raw = tree.get(SPEC_KEY) if tree is not None else None
    return Spec(**json.loads(raw)) if raw else None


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
