"""``perturbed-brdf convert``: Convert Materials on a scene file, headless (.blend, .glb, .gltf).

Opens the file (a glTF through Blender's bundled importer), runs the add-on's own Convert
Materials operator on every mesh object or the ones named, and saves the result to OUT (.blend)
with the maps baked beside it and packed. The run is planned first: OUT never replaces the
input, and a map or OUT that exists is replaced only when it is an earlier output of ours and
``--force`` is given; anything else refuses the run (exit 2) before any work. One line per
material converted or left as it is (with the reason); a progress line per object.
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from ..core.bake import DEFAULT_LAYOUT, LAYOUTS
from ..core.brdf import METHODS
from ..core.imageio import FORMATS
from . import refusal
from .refusal import Refused

EPILOG = """examples:
  perturbed-brdf convert scene.blend -o scene_pb.blend
  perturbed-brdf convert asset.glb -o asset_pb.blend --objects Helmet --backend nodes
  perturbed-brdf convert scene.blend -o scene_pb.blend --force      (replace our earlier output)
The original materials stay in OUT (Use Original in the add-on's panel switches back)."""



def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", metavar="IN", help="the scene file: .blend, .glb or .gltf")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="required: the converted .blend (maps beside it)")
    p.add_argument("--objects", nargs="+", metavar="NAME", help="only these objects (default: every mesh)")
    p.add_argument("--lights", nargs="+", metavar="NAME", help="wire these lamps (default: every lamp)")
    p.add_argument("--method", default="exact", choices=METHODS, help="the material's method (default exact)")
    p.add_argument("--backend", choices=("auto", "osl", "nodes"), default="auto",
                   help="auto: nodes for EEVEE and GPU scenes, OSL for Cycles on the CPU (default)")
    p.add_argument("--layout", choices=tuple(LAYOUTS), default=DEFAULT_LAYOUT,
                   help=f"the offset map's layout (default {DEFAULT_LAYOUT})")
    p.add_argument("--format", choices=tuple(FORMATS), default="exr", help="the maps' storage (default exr)")
    p.add_argument("--maps", metavar="FOLDER", default=None,
                   help="where the baked maps go (default: beside OUT; created if missing); they are packed into OUT either way")
    p.add_argument("--json", metavar="FILE", default=None,
                   help="also write what was converted and what was left, with the reasons, as JSON")
    p.add_argument("--force", action="store_true", help="replace our own earlier outputs (never the input)")


def _ours_blend(path: Path) -> bool:
    """Whether ``path`` is a .blend this command wrote (it holds a converted material)."""
    import bpy
    try:
        with bpy.data.libraries.load(str(path)) as (src, _):
            names = list(src.materials)
    except OSError:  # not a .blend at all
        return False
    return any(n.endswith(convert_suffix()) for n in names)


def convert_suffix() -> str:
    from ..blender.convert import SUFFIX
    return SUFFIX


def _check_maps(plans: dict, opts, maps: Path, src: Path, force: bool) -> str | None:
    """Why the maps this run would bake cannot be written (None: they can): two images to one
    file, the input, or a file that is not an earlier map of ours (that one only with force)."""
    import bpy

    from ..blender import baking
    from .bake import _ours
    seen: dict[str, str] = {}
    for plan in plans.values():
        stem = bpy.path.clean_name(Path(plan.image.name).stem)
        for target in (p for p in baking.output_paths(stem, opts, maps, True) if p is not None):
            if str(target) in seen and seen[str(target)] != plan.image.name:
                return f"{target}: two normal images would be baked to it; refusing the run"
            seen[str(target)] = plan.image.name
            if target.exists():
                if target.resolve() == src.resolve():
                    return f"{target}: is the input; refusing to overwrite it"
                if _ours(target) is None:
                    return f"{target}: exists and is not a map baked by perturbed_brdf; refusing to replace it"
                if not force:
                    return f"{target}: exists (an earlier bake); use --force to replace it"
    return None


def _record(mats: list, left: dict, src: Path, out: Path) -> dict:
    """What became of each material (a line each, and the --json record)."""
    from ..blender import convert
    record = {"input": str(src), "output": str(out), "converted": {}, "left": {}}
    for m in mats:
        twin = convert.twin_of(m)
        if twin is not None:
            record["converted"][m.name] = twin.name
            print(f"converted {m.name!r} -> {twin.name!r}")
        else:
            record["left"][m.name] = left.get(m.name, "its conversion failed (see the lines above)")
            print(f"left {m.name!r} as it is: {record['left'][m.name]}")
    return record


def run(args: argparse.Namespace) -> int:
    """Plan, convert and save (see the module's docstring); 0 when every convertible material
    was converted, 1 when one failed, 2 when the run was refused."""
    src, out = refusal.scene_file(args.input), Path(args.output)
    if out.suffix.lower() != ".blend":
        raise Refused(f"{out}: the output must be a .blend")
    if out.exists() and os.path.realpath(out) == os.path.realpath(src):
        raise Refused(f"{out}: is the input; refusing to overwrite it")
    if not out.parent.is_dir():
        raise Refused(f"{out.parent}: no such folder")
    refusal.writable_file(out)
    maps = refusal.writable_folder(Path(args.maps) if getattr(args, "maps", None) else out.parent)
    if getattr(args, "json", None):
        refusal.writable_file(args.json)
    from ..blender import runtime  # noqa: F401 - bpy's paths first
    import bpy

    import perturbed_brdf
    from ..blender import baking, convert
    if out.exists():
        if not _ours_blend(out):
            raise Refused(f"{out}: exists and was not written by perturbed-brdf convert; refusing to replace it")
        if not args.force:
            raise Refused(f"{out}: exists (an earlier conversion); use --force to replace it")
    t0 = time.monotonic()
    from ..harness import scene_file
    try:
        scene_file.open_scene(src)
    except scene_file.SceneFileError as e:
        raise Refused(str(e))
    perturbed_brdf.register()
    scene = bpy.context.scene
    obs = [o for o in scene.objects if o.type == "MESH"]
    if args.objects:
        missing = [n for n in args.objects if n not in scene.objects]
        if missing:
            raise Refused(f"no object named {', '.join(repr(n) for n in missing)} in {src.name}")
        obs = [scene.objects[n] for n in args.objects]
    s = scene.perturbed_brdf
    s.method, s.layout, s.format = args.method, args.layout, args.format
    s.backend = "AUTO" if args.backend == "auto" else args.backend
    s.output_dir, s.pack_map = str(maps), True

    # the plan: every map this run writes, checked before any work
    mats = []
    for o in obs:
        mats += [sl.material for sl in o.material_slots if sl.material is not None and sl.material not in mats]
    plans, left = {}, {}
    for m in mats:
        try:
            plans[m.name] = convert.analyse(m)
        except convert.Unconvertible as e:
            left[m.name] = str(e)
    why = _check_maps(plans, baking.options_from_settings(s, source="normal"), maps, src, args.force)
    if why:
        raise Refused(why)

    maps.mkdir(parents=True, exist_ok=True)
    lights = ",".join(args.lights) if args.lights else ""
    for i, o in enumerate(obs, 1):
        print(f"[{i}/{len(obs)}] {o.name} ({time.monotonic() - t0:.0f} s)", flush=True)
        with bpy.context.temp_override(selected_objects=[o], active_object=o):
            bpy.ops.perturbed_brdf.convert_materials(object_names=o.name, lights=lights)
    record = _record(mats, left, src, out)
    done = len(record["converted"])
    from ..core.io_atomic import atomic_path, atomic_write_text
    with atomic_path(out) as tmp:
        runtime.save_copy(tmp)
    if getattr(args, "json", None):
        import json
        atomic_write_text(Path(args.json), json.dumps(record, indent=1))
    print(f"{done} material(s) converted, {len(mats) - done} left; saved {out} ({time.monotonic() - t0:.0f} s)")
    return 0 if done or not plans else 1

