"""Scene settings of the add-on (``scene.perturbed_brdf``): what the panel shows and the
operators read. Scripts set the same properties, then call the operators."""

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, FloatVectorProperty,
                       PointerProperty, StringProperty)

from ..core import bake, brdf, contract, imageio, sines
from ..core.choice import AUTO
from . import runtime, words


#: One 8-bit display level of white, the Error Budget's unit.
LEVEL = 1.0 / 255.0


def budget(settings) -> float:
    """The Error Budget as the radiance error the sine choice accepts (``core.choice``)."""
    return settings.budget_levels * LEVEL


class PerturbedBRDFSettings(bpy.types.PropertyGroup):
    # -- source
    source_kind: EnumProperty(name="Source", description="Where the map to bake comes from", items=[
        ("IMAGE", "Image", "An image datablock (packed and generated images are baked from their pixels)"),
        ("FILE", "File", "An image file on disk")], default="IMAGE")
    image: PointerProperty(name="Image", type=bpy.types.Image, description="Height or normal map to bake")
    filepath: StringProperty(name="File", subtype="FILE_PATH", description="Height or normal map file to bake")
    source: EnumProperty(name="Map", description="What the source image holds", items=[
        ("height", "Height Map", "Grey heights (white is high): the relief is computed from their slopes"),
        ("normal", "Normal Map", "A tangent-space normal map (bluish): its normals are used as they are")])
    # Soft limits only: a hard limit would clamp a script's value before an operator could
    # refuse it (contract.LIMITS; the operators check and report).
    strength: FloatProperty(name="Strength", default=bake.DEFAULT_STRENGTH, soft_min=1e-4, soft_max=100.0,
                            description="Height difference, in texel widths, of a full-range step (> 0)")
    filter: EnumProperty(name="Filter", items=words.items(words.FILTERS, bake.FILTERS), default="central",
                         description="How slopes are computed from the heights")
    edges: EnumProperty(name="Edges", items=words.items(words.EDGES, bake.EDGES), default="wrap",
                        description="What the slopes read past the image's edge")
    convention: EnumProperty(name="Convention", description="Which way the normal map's green channel points",
                             items=[("opengl", "OpenGL (Blender)", "Green points up the texture (+V): Blender, "
                                                                   "Substance's OpenGL export, glTF"),
                                    ("directx", "DirectX", "Green points down the texture (-V): Unreal, "
                                                           "Substance's DirectX export")])
    flip_x: BoolProperty(name="Flip X", default=False,
                         description="The normal map has x (red) negated, as some tools write it")
    layout: EnumProperty(name="Layout", items=words.items(words.LAYOUTS, tuple(words.LAYOUTS)),
                         default=bake.DEFAULT_LAYOUT, description="What the baked map stores in its channels")
    format: EnumProperty(name="Format", items=words.items(words.FORMATS, tuple(imageio.FORMATS)), default="exr",
                         description="The baked map's file format")
    output_dir: StringProperty(name="Output Folder", subtype="DIR_PATH", default="//",
                               options=runtime.blend_relative_path(),
                               description="Where baked maps go (// is the .blend's folder; in a file not "
                                           "saved yet, packed maps go into the file)")
    # -- results of the bake (what Create Material uses)
    map_image: PointerProperty(name="Offset Map", type=bpy.types.Image,
                               description="The baked offset map the material reads (the bake sets it)")
    normal_image: PointerProperty(name="Normal Map", type=bpy.types.Image,
                                  description="For the classic method (the bake writes one beside the offset map)")
    # -- material
    method: EnumProperty(name="Method", items=words.items(words.METHODS, brdf.METHODS), default="exact",
                         description="How the relief bends the lighting")
    sine_g: EnumProperty(name="Sine", description="How the shader computes the sine of the lighting angle",
                         items=[(AUTO, "Auto (cheapest within budget)",
                                 "The cheapest approximation within the Error Budget: leave it on Auto")]
                         + words.items(words.SINES, sines.SINE_NAMES), default=AUTO)
    sine_dg: EnumProperty(name="Offset Sine", description="How the shader gets the sine of the map's offset angle",
                          items=[(AUTO, "Auto (from the map when it has it)",
                                  "Read from the map when it stores the sine, else as Sine: leave it on Auto")]
                          + words.items(words.SINES, sines.SINE_NAMES)
                          + [(brdf.SINE_DG_FROM_MAP, "From the Map", "Read the stored sine: exact and cheapest, "
                                                                     "with a layout that stores it")],
                          default=AUTO)
    filtered: EnumProperty(name="Filtered Map", description="What the material does where the renderer averages "
                                                            "(mip-maps) the map", items=[
        (AUTO, "Auto (where the camera minifies it)",
         "Renormalize where the renderer mip-maps the map and the camera shrinks it; as baked otherwise")]
        + words.items(words.FILTERED, brdf.FILTERED), default=AUTO)
    # in 8-bit levels, as a person thinks of it; a plain value (a get/set pair here crashes the 4.2
    # pip module at exit); ``budget()`` gives the radiance the choice compares against
    budget_levels: FloatProperty(name="Error Budget", default=0.5, min=1e-4, max=255.0, precision=2,
                                 description="Worst error Auto may accept, in 8-bit levels of white: "
                                             "0.5 cannot show in an 8-bit image; raise it for speed")
    exponent: FloatProperty(name="Exponent", default=50.0, soft_min=contract.LIMITS["exponent"][0],
                            soft_max=contract.LIMITS["exponent"][1], description="Blinn-Phong exponent n (1 to 10000)")
    diffuse_color: FloatVectorProperty(name="Diffuse", subtype="COLOR", size=3, min=0, default=(0.8, 0.8, 0.8),
                                       description="The surface's colour under light (Lambert)")
    specular_color: FloatVectorProperty(name="Specular", subtype="COLOR", size=3, min=0, default=(1.0, 1.0, 1.0),
                                        description="The highlight's colour (Blinn-Phong); black for a matte "
                                                    "surface")
    ambient: FloatProperty(name="Ambient", default=0.05, soft_min=0.0, soft_max=1.0,
                           description="Ambient term (>= 0), used when the world is not a plain colour "
                                       "or World Ambient is off")
    world_ambient: BoolProperty(name="World Ambient", default=True,
                                description="A plain-colour world drives the ambient term (kd x world colour)")
    radiometry: EnumProperty(name="Lamps", description="How the material reads Blender's lamps", items=[
        ("blender", "As Blender", "Lamps as Blender defines them: falloff, spot cone, 1/pi of Lambert (sits "
                                  "beside native materials)"),
        ("paper", "Falloff-free", "The paper's lamp: a direction or position with constant strength")],
        default=contract.DEFAULTS["Radiometry"])
    pack_map: BoolProperty(name="Pack Maps", default=True,
                           description="Pack the maps into the .blend so it renders anywhere (a render farm)")
    backend: EnumProperty(name="Backend", description="What the material is built as, for the engine that "
                                                  "renders it",
                           items=words.items(words.BACKENDS, (AUTO, "osl", "nodes", "nodes_generic")), default=AUTO)
    switch_engine: BoolProperty(name="Switch to Cycles OSL", default=True,
                                description="Switch the scene to Cycles with Open Shading Language when needed")


CLASSES = (PerturbedBRDFSettings,)


def register() -> None:
    bpy.types.Scene.perturbed_brdf = PointerProperty(type=PerturbedBRDFSettings)


def unregister() -> None:
    del bpy.types.Scene.perturbed_brdf
