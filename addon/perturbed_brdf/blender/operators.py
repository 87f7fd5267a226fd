"""Operators: Bake Offset Map, Create Material, Wire Lights, Convert Materials, Use Original /
Use Perturbed.

Each one validates its input first and reports a clear error without changing anything;
every one runs headless (``bpy.ops.perturbed_brdf.*()`` from a script, no editor needed).
"""

import json

import bpy
from bpy.props import EnumProperty, StringProperty

from ..core import choice, contract, imageio
from . import baking, convert, filtering, material, props, wiring, words



def reported(execute):
    """Turn an unexpected exception into one ERROR report (the traceback goes to the console),
    so that a user never sees a traceback in place of a message."""
    import functools
    import traceback

    @functools.wraps(execute)
    def wrapper(self, context):
        try:
            return execute(self, context)
        except Exception as e:  # noqa: BLE001 - the last line of defence, by design
            traceback.print_exc()
            self.report({"ERROR"}, f"{self.bl_label} failed: {type(e).__name__}: {e}")
            return {"CANCELLED"}
    return wrapper


def _settings(context):
    return context.scene.perturbed_brdf


def _target_object(context, name: str):
    if name:
        ob = bpy.data.objects.get(name)
        if ob is None:
            raise choice.ChoiceError(f"no object named {name!r}")
        return ob
    ob = context.active_object if hasattr(context, "active_object") else None
    if ob is None:
        ob = context.view_layer.objects.active
    if ob is None:
        raise choice.ChoiceError("no active object: select a mesh, or give object_name")
    return ob


def _check_material_settings(s) -> None:
    """The material's numbers within their limits (``contract.LIMITS``), else ChoiceError."""
    for name in ("exponent", "ambient"):
        bad = contract.out_of_range(name, getattr(s, name))
        if bad:
            raise choice.ChoiceError(bad)


class _SceneOperator:
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return context.scene is not None and hasattr(context.scene, "perturbed_brdf")


class PERTURBED_BRDF_OT_bake_offset_map(_SceneOperator, bpy.types.Operator):
    """Bake a cosine-offset map (and a normal map) from the chosen height or normal map"""

    bl_idname = "perturbed_brdf.bake_offset_map"
    bl_label = "Bake Offset Map"

    @reported
    def execute(self, context):
        s = _settings(context)
        bad = contract.out_of_range("strength", s.strength) if s.source == "height" else ""
        if bad:
            self.report({"ERROR"}, f"bake {bad}")
            return {"CANCELLED"}
        wm = context.window_manager
        wm.progress_begin(0, 100)
        try:
            result = baking.bake_from_settings(s, progress=lambda f: wm.progress_update(int(100 * f)))
        except (baking.BakeInputError, imageio.ImageError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        s.map_image = baking.load_map(result.output, s.pack_map, s.layout)
        if result.normal_output:
            s.normal_image = baking.load_map(result.normal_output, s.pack_map)
        else:  # baked from a normal map: that map is the classic method's image
            s.normal_image = baking.classic_source(s) or s.normal_image
        for w in result.warnings:
            self.report({"WARNING"}, w)
        self.report({"INFO"}, f"baked {result.width}x{result.height} {s.layout} map to {result.output}")
        return {"FINISHED"}


class PERTURBED_BRDF_OT_create_material(_SceneOperator, bpy.types.Operator):
    """Build the Perturbed BRDF material on the active or named object from the baked map (the material
    it replaces is kept: Use Original switches back)"""

    bl_idname = "perturbed_brdf.create_material"
    bl_label = "Create Material"

    object_name: StringProperty(name="Object", description="Object to build on (default: the active one)")

    @classmethod
    def description(cls, context, properties):
        s = getattr(context.scene, "perturbed_brdf", None) if context.scene else None
        backend = cls._backend(context.scene, s)[0] if s is not None else "osl"
        what = {"osl": "an OSL shader (Cycles on the CPU, with traced shadows)",
                "nodes": "a node tree built for this choice (EEVEE, with its shadows; Cycles on the GPU, without)",
                "nodes_generic": "the switchable node group (every method and sine on the node)"}[backend]
        return (f"Build the Perturbed BRDF material on the active object as {what}; the material it "
                "replaces is kept (Use Original switches back)")

    @reported
    def execute(self, context):
        s = _settings(context)
        scene = context.scene
        try:
            ob = _target_object(context, self.object_name)
            if ob.type != "MESH":
                raise choice.ChoiceError(f"{ob.name!r} is a {ob.type.lower()}, not a mesh")
            if not ob.data.uv_layers:
                raise choice.ChoiceError(f"{ob.name!r} has no UV map: the map and its tangents need one "
                                         "(unwrap it first)")
            _check_material_settings(s)
            classic = s.method == "classic"
            img = s.normal_image if classic else s.map_image
            if img is None:
                raise choice.ChoiceError("no normal map: bake one first (or choose it)" if classic else
                                         "no offset map: bake one first (or choose it)")
            layout = None if classic else baking.map_layout(img)
            sine_g, sine_dg, why = choice.choose_sines(s.method, layout, s.exponent, props.budget(s),
                                                        s.sine_g, s.sine_dg)
            backend, backend_why = self._backend(scene, s)
            engine_msg = self._engine_check(scene, s) if backend == "osl" else ""
            view = filtering.texels_per_pixel(ob, scene, img)
            # the material's image nodes interpolate Linear: every read averages texels
            neighbours = None if classic else baking.map_neighbours(img)
            filtered, fwhy = choice.choose_filtered(s.method, s.filtered,
                                                    max_texels_per_pixel=view["max_texels_per_pixel"],
                                                    neighbours=neighbours, exponent=s.exponent)
            wiring.refuse_linked(self._wired_before(ob)[0])  # the rebuild re-wires them: refused first
        except ValueError as e:  # ChoiceError, or a lamp the wiring refuses
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        why.update(backend=backend, backend_reason=backend_why, filtered=filtered,
                   filtered_reason=fwhy["filtered"], footprint=view, neighbours=neighbours, interpolation="Linear")
        lamps, gone = self._wired_before(ob)
        mat, _, kept = material.build_for_object(ob, s, sine_g=sine_g, sine_dg=sine_dg, layout=layout,
                                                 record=why, backend=backend, filtered=filtered)
        if kept:
            self.report({"INFO"}, kept)
        if lamps:  # a rebuild keeps the lamps the material was wired to
            wired = wiring.wire_lights(mat, lamps, scene=scene, world_ambient=s.world_ambient)
            self.report({"INFO"}, f"re-wired {len(lamps)} lamp(s): {', '.join(wired)}")
            _report_lighting(self, mat)
        if gone:
            self.report({"WARNING"}, f"lamps wired before are gone and not re-wired: {', '.join(gone)}")
        if backend != "osl":
            self.report({"INFO"}, f"backend {backend}: {words.NODE_SHADOWS_NOTE}")
        warning = material.unpacked_warning(backend, (img,))
        if warning:
            self.report({"WARNING"}, warning)
        if engine_msg:
            self._switch(scene)
            self.report({"INFO"}, engine_msg)
        if s.backend == choice.AUTO:
            self.report({"INFO"}, f"backend {backend}: {backend_why}")
        self.report({"INFO"}, f"material {mat.name!r} on {ob.name!r}: {s.method}, sin g {sine_g}, "
                              f"sin dg {sine_dg} ({why.get('sine_g', '')}); filtered map: {filtered} "
                              f"({why['filtered_reason']})")
        return {"FINISHED"}

    @staticmethod
    def _wired_before(ob) -> tuple[list, list[str]]:
        """The lamps (objects) the object's current Perturbed BRDF material is wired to, and the
        names of those that no longer exist as lamps."""
        old = ob.active_material
        if old is None or material.RECORD not in old:
            return [], []
        names = json.loads(old[material.RECORD]).get("lamps") or []
        found = [bpy.data.objects.get(n) for n in names]
        ok = [o for o in found if o is not None and o.type == "LIGHT" and wiring.in_use(o)]
        return ok, [n for n, o in zip(names, found) if o not in ok]

    @staticmethod
    def _backend(scene, s) -> tuple[str, str]:
        if s.backend != choice.AUTO:
            return s.backend, "chosen by the user"
        if scene.render.engine == "BLENDER_EEVEE" or scene.render.engine.startswith("BLENDER_EEVEE"):
            return "nodes", "the scene renders with EEVEE, which has no OSL"
        if scene.render.engine == "CYCLES" and scene.cycles.device == "GPU":
            return "nodes", ("Cycles renders on the GPU: OSL runs there only with OptiX, whose trace() finds no "
                             "shadow; the node material takes Cycles' own shadows")
        return "osl", "Cycles on the CPU (or another engine: switched to Cycles when allowed)"

    @staticmethod
    def _engine_check(scene, s) -> str:
        ok = scene.render.engine == "CYCLES" and scene.cycles.shading_system and scene.cycles.device == "CPU"
        if ok:
            return ""
        if not s.switch_engine:
            raise choice.ChoiceError(f"the scene renders with {scene.render.engine.title()}; the OSL material "
                                     "needs Cycles with Open Shading Language on the CPU (enable "
                                     "'Switch to Cycles OSL' or switch it yourself)")
        return "switched the scene to Cycles, CPU, Open Shading Language (the shader needs them)"

    @staticmethod
    def _switch(scene) -> None:
        scene.render.engine = "CYCLES"
        scene.cycles.device = "CPU"
        scene.cycles.shading_system = True


def _ours(ob) -> bool:
    m = ob.active_material if ob is not None and ob.type == "MESH" else None
    return m is not None and material.RECORD in m


class PERTURBED_BRDF_OT_wire_lights(_SceneOperator, bpy.types.Operator):
    """Light the selected meshes' Perturbed BRDF materials by the selected lamps (every lamp when none is
    selected), in either selection order: one shader node per lamp, following it as it moves"""

    bl_idname = "perturbed_brdf.wire_lights"
    bl_label = "Wire Lights"

    object_name: StringProperty(name="Object", description="Object whose material to wire (default: the "
                                                           "selected and active meshes with a Perturbed BRDF "
                                                           "material)")
    lights: StringProperty(name="Lamps", description="Comma-separated lamp names (default: the selected "
                                                     "lamps, else every lamp in the scene)")

    @reported
    def execute(self, context):
        try:
            mats = self._materials(context)
            lamps = self._lamps(context)
            wiring.refuse_linked(lamps)
        except ValueError as e:  # ChoiceError, or a lamp the wiring refuses: one line, nothing changed
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        for mat in mats:
            wired = wiring.wire_lights(mat, lamps, scene=context.scene,
                                       world_ambient=_settings(context).world_ambient)
            self.report({"INFO"}, f"wired {len(wired)} lamp(s) to {mat.name!r}: {', '.join(wired)}")
            _report_lighting(self, mat)
        return {"FINISHED"}

    def _materials(self, context) -> list:
        """The materials to wire: the named object's, else those of every selected mesh and of the
        active object that have one (Blender's habit: the lamps may be selected or active too)."""
        if self.object_name:
            ob = _target_object(context, self.object_name)
            if not _ours(ob):
                raise choice.ChoiceError(f"{ob.name!r} has no Perturbed BRDF material: run Create Material first")
            return [ob.active_material]
        active = getattr(context, "active_object", None) or context.view_layer.objects.active
        picked = list(dict.fromkeys([*(getattr(context, "selected_objects", None) or []), active]))
        mats = list(dict.fromkeys(o.active_material for o in picked if _ours(o)))
        if not mats:
            raise choice.ChoiceError("no selected mesh has a Perturbed BRDF material: select the mesh (after "
                                     "Create Material) and the lamps to wire, in either order")
        return mats

    def _lamps(self, context, required: bool = True) -> list:
        scene = context.scene
        if self.lights:
            out = []
            for name in (n.strip() for n in self.lights.split(",") if n.strip()):
                ob = bpy.data.objects.get(name)
                if ob is None or ob.type != "LIGHT":
                    raise choice.ChoiceError(f"no lamp named {name!r}")
                out.append(ob)
        else:
            sel = [o for o in getattr(context, "selected_objects", []) or [] if o.type == "LIGHT"]
            out = sel or [o for o in scene.objects if o.type == "LIGHT"]
        if not out and required:
            raise choice.ChoiceError("no lamp in the scene: add one first")
        return out


def _named_objects(context, names: str, kind: str = "MESH") -> list:
    """The objects named (comma-separated) or, with none named, the selected ones of ``kind``
    (the active one when nothing is selected)."""
    if names:
        out = []
        for name in (n.strip() for n in names.split(",") if n.strip()):
            ob = bpy.data.objects.get(name)
            if ob is None:
                raise choice.ChoiceError(f"no object named {name!r}")
            out.append(ob)
        return out
    sel = [o for o in getattr(context, "selected_objects", []) or [] if o.type == kind]
    if not sel:
        active = getattr(context, "active_object", None) or context.view_layer.objects.active
        sel = [active] if active is not None and active.type == kind else []
    return sel


class PERTURBED_BRDF_OT_convert_materials(_SceneOperator, bpy.types.Operator):
    """Convert every material slot of the selected objects to Perturbed BRDF, keeping the artist's textures;
    the originals stay in the file (Use Original switches back)"""

    bl_idname = "perturbed_brdf.convert_materials"
    bl_label = "Convert Materials"

    object_names: StringProperty(name="Objects", description="Comma-separated object names (default: the "
                                                             "selected meshes)")
    lights: StringProperty(name="Lamps", description="Comma-separated lamp names (default: the selected "
                                                     "lamps, else every lamp in the scene)")

    @reported
    def execute(self, context):
        s = _settings(context)
        scene = context.scene
        try:
            objects = _named_objects(context, self.object_names)
            if not objects:
                raise choice.ChoiceError("no mesh selected: select the objects to convert (or give object_names)")
            _check_material_settings(s)
            backend, _ = PERTURBED_BRDF_OT_create_material._backend(scene, s)
            engine_msg = PERTURBED_BRDF_OT_create_material._engine_check(scene, s) if backend == "osl" else ""
            folder = baking.output_folder(s.output_dir, s.pack_map)
            lamps = PERTURBED_BRDF_OT_wire_lights._lamps(self, context, required=False)
            wiring.refuse_linked(lamps)
        except (ValueError, baking.BakeInputError) as e:  # ChoiceError, a lamp the wiring refuses
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        done, left, slots = {}, {}, 0
        wm = context.window_manager
        mats = []
        for ob in objects:
            if ob.type != "MESH" or not ob.data.uv_layers:
                why = "not a mesh" if ob.type != "MESH" else "no UV map (the map and its tangents need one)"
                self.report({"WARNING"}, f"object {ob.name!r}: left as it is: {why}")
                continue
            mats += [sl.material for sl in ob.material_slots if sl.material is not None and sl.material not in mats]
        wm.progress_begin(0, max(1, len(mats)))
        try:
            for i, mat in enumerate(mats):
                twin = convert.twin_of(mat)
                if twin is None and material.RECORD not in mat:
                    try:
                        twin, lines = convert.convert(mat, s, folder, backend=backend, lamps=lamps, scene=scene)
                    except (convert.Unconvertible, choice.ChoiceError, baking.BakeInputError,
                            imageio.ImageError) as e:
                        left[mat.name] = str(e)
                        continue
                    for level, line in lines:
                        self.report({level}, f"{mat.name!r}: {line}")
                if twin is not None:
                    done[mat.name] = twin
                wm.progress_update(i + 1)
        finally:
            wm.progress_end()
        for ob in objects:
            for sl in getattr(ob, "material_slots", ()):
                if sl.material is not None and sl.material.name in done:
                    sl.material = done[sl.material.name]
                    slots += 1
        for name, twin in done.items():
            self.report({"INFO"}, f"converted {name!r} -> {twin.name!r}")
        for name, why in left.items():
            self.report({"WARNING"}, f"left {name!r} as it is: {why}")
        if engine_msg and done:
            PERTURBED_BRDF_OT_create_material._switch(scene)
            self.report({"INFO"}, engine_msg)
        if not lamps and done:
            self.report({"WARNING"}, "no lamp in the scene: add lamps and run Wire Lights on the converted objects")
        if done and backend != "osl":
            self.report({"INFO"}, f"backend {backend}: {words.NODE_SHADOWS_NOTE}")
        self.report({"INFO"}, f"Convert Materials: {len(done)} converted ({slots} slot(s)), {len(left)} left as they "
                              f"are; Use Original switches back")
        return {"FINISHED"} if done or not left else {"CANCELLED"}


class PERTURBED_BRDF_OT_use_material(_SceneOperator, bpy.types.Operator):
    """Switch every converted slot of the selected objects (all objects when none is selected) between the
    artist's original material and its Perturbed BRDF twin"""

    bl_idname = "perturbed_brdf.use_material"
    bl_label = "Use Original / Perturbed"

    which: EnumProperty(name="Use", items=[("original", "Original", "The artist's material"),
                                           ("perturbed", "Perturbed", "The converted Perturbed BRDF twin")],
                        description="Which of the two materials the slots show")
    object_names: StringProperty(name="Objects", description="Comma-separated object names (default: the "
                                                             "selected objects, every object when none is selected)")

    @classmethod
    def description(cls, context, properties):
        if properties.which == "original":
            return ("Show the artist's own material again in every converted or rebuilt slot of the selected "
                    "objects (all objects when none is selected); nothing is deleted")
        return ("Show the Perturbed BRDF material again in every slot that had it, on the selected objects "
                "(all objects when none is selected)")

    @reported
    def execute(self, context):
        try:
            objects = _named_objects(context, self.object_names) if self.object_names else None
        except choice.ChoiceError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        selected = [o for o in getattr(context, "selected_objects", []) or []]
        objects = objects or selected or list(context.scene.objects)
        n = convert.use(objects, self.which)
        whose = ("the named objects" if self.object_names else "the selected objects" if selected
                 else "every object in the scene")
        self.report({"INFO"}, f"{n} slot(s) of {whose} now use the {self.which} material")
        return {"FINISHED"}


def _report_lighting(op, mat) -> None:
    """What the wiring built that a user must know: lamps without shadows, an area lamp's
    approximation."""
    light = json.loads(mat[material.RECORD]).get("lighting", {})
    for engine in ("cycles", "eevee"):
        if light.get(engine):
            op.report({"INFO"}, light[engine])
    areas = [b["name"] for b in light.get("lamps", []) if b["type"] == "area"]
    if areas:
        op.report({"INFO"}, f"area lamp(s) {', '.join(areas)} lit as their power from the centre "
                            "(an approximation, exact far from the lamp)")
    op.report({"INFO"}, f"ambient: {light.get('ambient', '')}")


CLASSES = (PERTURBED_BRDF_OT_bake_offset_map, PERTURBED_BRDF_OT_create_material,
           PERTURBED_BRDF_OT_wire_lights, PERTURBED_BRDF_OT_convert_materials, PERTURBED_BRDF_OT_use_material)
