"""Sidebar panels ("Perturbed BRDF" tab) in the Shader Editor and the Image Editor."""
from __future__ import annotations

import bpy

from ..core import brdf


def draw_bake(layout, s) -> None:
    col = layout.column(align=False)
    col.use_property_split = True
    col.use_property_decorate = False
    col.prop(s, "source_kind")
    if s.source_kind == "IMAGE":
        col.template_ID(s, "image", open="image.open")
    else:
        col.prop(s, "filepath")
    col.prop(s, "source")
    if s.source == "height":
        col.prop(s, "strength")
        col.prop(s, "filter")
        col.prop(s, "edges")
    else:
        col.prop(s, "convention")
        col.prop(s, "flip_x")
    col.prop(s, "layout")
    col.prop(s, "format")
    col.prop(s, "output_dir")
    col.prop(s, "pack_map")
    if not s.pack_map and s.backend in ("AUTO", "osl"):
        layout.label(text="Unpacked maps render filtered with OSL", icon="ERROR")
    layout.operator("perturbed_brdf.bake_offset_map", icon="RENDER_STILL")


def shadow_line(s, mat) -> str:
    """The panel's line on shadows: the active material's case where it is wired, else what
    the chosen backend gives."""
    import json
    rec = json.loads(mat["perturbed_brdf"]) if mat is not None and "perturbed_brdf" in mat else {}
    light = rec.get("lighting", {})
    cases = [light[k] for k in ("cycles", "eevee") if light.get(k)]  # Cycles' from this version on
    if cases:
        return "; ".join(cases)
    if s.backend in ("nodes", "nodes_generic"):
        return "Shadows: the engine's own (Cycles on the CPU and GPU, EEVEE)"
    return ""


def draw_material(layout, s, mat=None) -> None:
    col = layout.column()
    col.use_property_split = True
    col.use_property_decorate = False
    col.prop(s, "map_image")
    col.prop(s, "normal_image")
    col.prop(s, "method")
    row = col.row()
    # only "as baked" applies to the isotropic and signed methods (brdf.FILTERED_METHODS)
    row.enabled = s.method in {m for ms in brdf.FILTERED_METHODS.values() if ms != brdf.METHODS for m in ms}
    row.prop(s, "filtered")
    if s.method != "classic":
        if s.method != "exact":
            col.prop(s, "sine_g")
        col.prop(s, "sine_dg")
        col.prop(s, "budget_levels")
    col.prop(s, "exponent")
    col.prop(s, "diffuse_color")
    col.prop(s, "specular_color")
    col.prop(s, "ambient")
    col.prop(s, "world_ambient")
    col.prop(s, "radiometry")
    col.prop(s, "backend")
    line = shadow_line(s, mat)
    if line:
        col.label(text=line, icon="LIGHT")
    from . import material
    backend = "osl" if s.backend in ("AUTO", "osl") else s.backend
    warning = material.unpacked_warning(backend, (s.normal_image if s.method == "classic" else s.map_image,))
    if warning:
        layout.label(text="Unpacked maps: the OSL render is filtered (pack them)", icon="ERROR")
    col.prop(s, "switch_engine")
    layout.operator("perturbed_brdf.create_material", icon="MATERIAL")
    layout.operator("perturbed_brdf.wire_lights", icon="LIGHT_SUN")
    layout.separator()
    layout.label(text="Textured materials (Principled + Normal Map):")
    layout.operator("perturbed_brdf.convert_materials", icon="NODE_MATERIAL")
    row = layout.row(align=True)
    row.operator("perturbed_brdf.use_material", text="Use Original").which = "original"
    row.operator("perturbed_brdf.use_material", text="Use Perturbed").which = "perturbed"


class _Base:
    bl_region_type = "UI"
    bl_category = "Perturbed BRDF"


class _ShaderEditor(_Base):
    bl_space_type = "NODE_EDITOR"

    @classmethod
    def poll(cls, context):
        return getattr(context.space_data, "tree_type", "") == "ShaderNodeTree"


class PERTURBED_BRDF_PT_shader_bake(_ShaderEditor, bpy.types.Panel):
    bl_label = "Bake Offset Map"

    def draw(self, context):
        draw_bake(self.layout, context.scene.perturbed_brdf)


class PERTURBED_BRDF_PT_shader_material(_ShaderEditor, bpy.types.Panel):
    bl_label = "Material and Lights"

    def draw(self, context):
        ob = context.object
        draw_material(self.layout, context.scene.perturbed_brdf, ob.active_material if ob is not None else None)


class PERTURBED_BRDF_PT_image_bake(_Base, bpy.types.Panel):
    bl_space_type = "IMAGE_EDITOR"
    bl_label = "Bake Offset Map"

    def draw(self, context):
        draw_bake(self.layout, context.scene.perturbed_brdf)


CLASSES = (PERTURBED_BRDF_PT_shader_bake, PERTURBED_BRDF_PT_shader_material, PERTURBED_BRDF_PT_image_bake)


def draw_object_menu(self, context) -> None:
    """Object menu entries (so F3 search finds them too)."""
    self.layout.separator()
    self.layout.operator("perturbed_brdf.convert_materials", text="Convert Materials to Perturbed BRDF",
                         icon="NODE_MATERIAL")
    self.layout.operator("perturbed_brdf.use_material", text="Use Original Materials").which = "original"
    self.layout.operator("perturbed_brdf.use_material", text="Use Perturbed BRDF Materials").which = "perturbed"


def register_menus() -> None:
    bpy.types.VIEW3D_MT_object.append(draw_object_menu)


def unregister_menus() -> None:
    bpy.types.VIEW3D_MT_object.remove(draw_object_menu)
