"""Scene settings of the add-on (``scene.perturbed_brdf``): what the panel shows and the
operators read. Scripts set the same properties, then call the operators."""

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty,
                       PointerProperty, StringProperty)

from ..core import bake, brdf, contract, sines
from ..core.choice import AUTO


def _items(names, descriptions=None):
    d = descriptions or {}
    return [(n, n.replace("_", " ").title() if n not in bake.LAYOUTS else n,
             d.get(n, "")) for n in names]


_SINE_DESC = {m.name: m.summary for m in sines.SINE_METHODS}
_METHOD_DESC = {k: v[0].upper() + v[1:] for k, v in brdf.METHOD_SUMMARY.items()}
_LAYOUT_DESC = bake.LAYOUT_SUMMARY
_FORMAT_EXT = {"exr": "float EXR", "exr-half": "half EXR", "png16": "16-bit PNG",
               "tiff16": "16-bit TIFF", "png8": "8-bit PNG (offsets under 3.6 deg read as flat)"}


class PerturbedBRDFSettings(bpy.types.PropertyGroup):
    # -- source
    source_kind: EnumProperty(name="Source", items=[
        ("IMAGE", "Image", "An image datablock (packed and generated images are baked from their pixels)"),
        ("FILE", "File", "An image file on disk")], default="IMAGE")
    image: PointerProperty(name="Image", type=bpy.types.Image, description="Height or normal map to bake")
    filepath: StringProperty(name="File", subtype="FILE_PATH", description="Height or normal map file to bake")
    source: EnumProperty(name="Map", items=[("height", "Height", "Grey heights"),
                                            ("normal", "Normal", "Tangent-space normal map")])
    # Soft limits only: a hard limit would clamp a script's value before an operator could
    # refuse it (contract.LIMITS; the operators check and report).
    strength: FloatProperty(name="Strength", default=4.0, soft_min=1e-4, soft_max=100.0,
                            description="Height difference, in texel widths, of a full-range step (> 0)")
    filter: EnumProperty(name="Filter", items=_items(bake.FILTERS), default="central")
    edges: EnumProperty(name="Edges", items=_items(bake.EDGES), default="wrap")
    convention: EnumProperty(name="Convention", items=[("opengl", "OpenGL (Blender)", "Green = +V"),
                                                       ("directx", "DirectX", "Green = -V")])
    flip_x: BoolProperty(name="Flip X", default=False,
                         description="The normal map has x (red) negated, as some tools write it")
    layout: EnumProperty(name="Layout", items=_items(tuple(bake.LAYOUTS), _LAYOUT_DESC), default="cos_sin_tilt")
    format: EnumProperty(name="Format", items=[(k, k, v) for k, v in _FORMAT_EXT.items()], default="exr")
    output_dir: StringProperty(name="Output Folder", subtype="DIR_PATH", default="//",
                               description="Where baked maps go (// is the .blend's folder)")
    # -- results of the bake (what Create Material uses)
    map_image: PointerProperty(name="Offset Map", type=bpy.types.Image)
    normal_image: PointerProperty(name="Normal Map", type=bpy.types.Image,
                                  description="For the classic method (the bake writes one beside the offset map)")
    # -- material
    method: EnumProperty(name="Method", items=_items(brdf.METHODS, _METHOD_DESC), default="exact")
    sine_g: EnumProperty(name="Sine", items=[(AUTO, "Auto", "The cheapest approximation within the error budget")]
                         + _items(sines.SINE_NAMES, _SINE_DESC), default=AUTO)
    sine_dg: EnumProperty(name="Offset Sine", items=[(AUTO, "Auto", "From the map when it stores sin dg, else as Sine")]
                          + _items(sines.SINE_NAMES, _SINE_DESC) + [(brdf.SINE_DG_FROM_MAP, "Map", "Read sin dg from the map")],
                          default=AUTO)
    filtered: EnumProperty(name="Filtered Map", items=[
        (AUTO, "Auto", "Renormalize the exact method's offset where the renderer mip-maps the map and the "
                       "camera minifies it; nothing otherwise")] + _items(brdf.FILTERED, brdf.FILTERED_SUMMARY),
        default=AUTO)
    budget: FloatProperty(name="Error Budget", default=0.5 / 255, min=1e-6, max=1.0, precision=5,
                          description="Worst radiance error Auto may accept (0.5/255: invisible in 8 bit)")
    exponent: FloatProperty(name="Exponent", default=50.0, soft_min=contract.LIMITS["exponent"][0],
                            soft_max=contract.LIMITS["exponent"][1], description="Blinn-Phong exponent n (1 to 10000)")
    diffuse_color: FloatVectorProperty(name="Diffuse", subtype="COLOR", size=3, min=0, default=(0.8, 0.8, 0.8))
    specular_color: FloatVectorProperty(name="Specular", subtype="COLOR", size=3, min=0, default=(1.0, 1.0, 1.0))
    ambient: FloatProperty(name="Ambient", default=0.05, soft_min=0.0, soft_max=1.0,
                           description="Ambient term (>= 0), used when the world is not a plain colour "
                                       "or World Ambient is off")
    world_ambient: BoolProperty(name="World Ambient", default=True,
                                description="A plain-colour world drives the ambient term (kd x world colour)")
    radiometry: EnumProperty(name="Lamps", items=[
        ("blender", "As Blender", "Lamps as Blender defines them: falloff, spot cone, 1/pi of Lambert (sits "
                                  "beside native materials)"),
        ("paper", "Falloff-free", "The paper's lamp: a direction or position with constant strength")],
        default=contract.DEFAULTS["Radiometry"])
    pack_map: BoolProperty(name="Pack Maps", default=True,
                           description="Pack the maps into the .blend so it renders anywhere (a render farm)")
    backend: EnumProperty(name="Backend", items=[
        (AUTO, "Auto", "Nodes for EEVEE and GPU rendering, OSL for Cycles on the CPU"),
        ("osl", "OSL", "The OSL script node (Cycles, CPU)"),
        ("nodes", "Nodes", "A node tree built for this material's choice (EEVEE, Cycles SVM, GPU)"),
        ("nodes_generic", "Nodes (switchable)",
         "The generic Perturbed BRDF group: every method and sine selectable on the node")], default=AUTO)
    switch_engine: BoolProperty(name="Switch to Cycles OSL", default=True,
                                description="Switch the scene to Cycles with Open Shading Language when needed")


CLASSES = (PerturbedBRDFSettings,)


def register() -> None:
    bpy.types.Scene.perturbed_brdf = PointerProperty(type=PerturbedBRDFSettings)


def unregister() -> None:
    del bpy.types.Scene.perturbed_brdf
