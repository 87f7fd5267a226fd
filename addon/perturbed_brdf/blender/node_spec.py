"""What a Perturbed BRDF node group is built for: its sockets and ``Spec``, the constant choices
of a specialized tree (bpy-free: names and choices from ``core.contract``)."""
from __future__ import annotations

from dataclasses import dataclass, replace

from ..core import brdf, contract

GROUP_NAME = "Perturbed BRDF"
PREFIX = "PB "
SPEC_KEY = "perturbed_brdf_spec"  # custom property on a specialized group: its Spec as JSON
_SEL = contract.SELECTORS


def default(sock: str) -> int:
    return contract.value(sock, contract.DEFAULTS[sock])


# (name, socket type, default) in the OSL shader's order
INPUTS = (
    ("Method", "NodeSocketInt", default("Method")), ("SineG", "NodeSocketInt", default("SineG")),
    ("SineDg", "NodeSocketInt", default("SineDg")), ("Layout", "NodeSocketInt", default("Layout")),
    ("Filtered", "NodeSocketInt", default("Filtered")),
    ("PerturbDiffuse", "NodeSocketInt", 1), ("IsotropicSign", "NodeSocketFloat", 1.0),
    ("OffsetMap", "NodeSocketColor", (1.0, 0.0, 1.0, 1.0)), ("OffsetMapAlpha", "NodeSocketFloat", 0.5),
    ("NormalMap", "NodeSocketColor", (0.5, 0.5, 1.0, 1.0)), ("UV", "NodeSocketVector", (0.0, 0.0, 0.0)),
    ("Tangent", "NodeSocketVector", (0.0, 0.0, 0.0)), ("TangentSign", "NodeSocketFloat", 0.0),
    ("LightType", "NodeSocketInt", default("LightType")), ("LightVector", "NodeSocketVector", (0.0, 0.0, 1.0)),
    ("Radiometry", "NodeSocketInt", default("Radiometry")),
    ("BumpCorrection", "NodeSocketInt", default("BumpCorrection")), ("LightAxis", "NodeSocketVector", (0.0, 0.0, -1.0)),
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
        return cls(name["Method"](values.get("Method", default("Method"))),
                   name["SineG"](values.get("SineG", default("SineG"))),
                   name["SineDg"](values.get("SineDg", default("SineDg"))),
                   name["Layout"](values.get("Layout", default("Layout"))),
                   name["LightType"](values.get("LightType", default("LightType"))),
                   bool(values.get("PerturbDiffuse", 1)),
                   radiometry=name["Radiometry"](values.get("Radiometry", default("Radiometry"))),
                   bump_correction=name["BumpCorrection"](values.get("BumpCorrection", default("BumpCorrection"))),
                   object_scale=bool(values.get("ObjectScale", 0)),
                   filtered=name["Filtered"](values.get("Filtered", default("Filtered"))))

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
