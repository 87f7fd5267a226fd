#!/usr/bin/env python3
"""What a converted material costs to render against the artist's original Principled BSDF.

  .venv/bin/python scripts/bench_convert.py [--model tests/data/gltf/NormalTangentTest.glb]
      [--size 320x240] [--samples 16] [--budget 240] [--json FILE]

Imports the model with Blender's glTF importer, lights it with a sun and a point lamp, converts
its material twice (Convert Materials' ``convert.convert``: the exact method on the OSL and on
the node backend), then times, by the project's timing protocol (``harness.timing``:
bracketed pairs, per-sample cost as the slope over three sample counts, paired ratios with
95 % Student-t intervals, the machine's load measured), the original and the
converted material in each of Cycles' shading systems: SVM (the node twin) and OSL (the
script twin), each as a ratio to the original in the same system. Prints a Markdown table.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default=str(ROOT / "tests" / "data" / "gltf" / "NormalTangentTest.glb"))
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--budget", type=float, default=240.0, help="seconds of timing at most (default 240)")
    ap.add_argument("--json", help="also write the numbers to this file")
    a = ap.parse_args(argv)
    from perturbed_brdf.blender import runtime
    runtime.setup()
    import addon_utils
    import bpy
    import mathutils

    import perturbed_brdf
    from perturbed_brdf.blender import convert
    from perturbed_brdf.harness import scene as sc
    from perturbed_brdf.harness import timing

    perturbed_brdf.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable("io_scene_gltf2", default_set=True)
    bpy.ops.import_scene.gltf(filepath=a.model)
    scene = bpy.context.scene
    w, h = (int(x) for x in a.size.split("x"))
    sc.cycles_settings(scene, osl=False, samples=a.samples, width=w, height=h, filter_width=1.5)
    ob = next(o for o in scene.objects if o.type == "MESH")
    sc.ortho_camera(scene, location=(0.0, -8.0, 0.0), rotation_deg=(90, 0, 0), scale=1.1 * max(ob.dimensions))
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = 2.5
    sun.rotation_euler = mathutils.Vector((0.45, -0.75, 0.5)).normalized().to_track_quat("Z", "Y").to_euler()
    point = bpy.data.objects.new("Point", bpy.data.lights.new("Point", "POINT"))
    point.data.energy, point.location = 120.0, (-1.2, -2.0, 1.4)
    for o in (sun, point):
        scene.collection.objects.link(o)
    original = ob.material_slots[0].material
    s = scene.perturbed_brdf
    s.method = "exact"
    with tempfile.TemporaryDirectory() as tmp:
        twins = {b: convert.convert(original, s, Path(tmp), backend=b, lamps=[sun, point], scene=scene)[0]
                 for b in ("nodes", "osl")}
        variants = {"original/svm": (original, False), "perturbed/svm": (twins["nodes"], False),
                    "original/osl": (original, True), "perturbed/osl": (twins["osl"], True)}

        def measure_one(key, warm_up):
            mat, osl = variants[key]
            ob.material_slots[0].material = mat
            scene.cycles.shading_system = osl
            return sc.sweep(scene, warm_up)
        ms, info = timing.run_pairs(list(variants), measure_one, lambda k: "original/" + k.split("/")[1],
                                      budget_s=a.budget)
    rows = {}
    for system in ("svm", "osl"):
        group = {k: v for k, v in ms.items() if k.endswith(system)}
        rows.update(timing.ratios(group, f"original/{system}"))
    load = info["load"]
    print(f"Blender {bpy.app.version_string}, {Path(a.model).name}, {w}x{h}, {a.samples} spp, "
          f"{max(info['pairs'].values())} bracketed pairs at most ({info['stopped']}); others used at most "
          f"{100 * (load['others_share_max'] or 0):.1f} % of the CPUs (busy: {load['busy']}).\n")
    print("| material | per-sample cost, CPU clock: ratio [95 % interval] | wall clock | end to end (CPU) |")
    print("|---|---|---|---|")

    def f(r):
        return "—" if r is None else f"{r['ratio']:.3f} [{r['low']:.3f}, {r['high']:.3f}]"
    for key, r in rows.items():
        print(f"| {key} | {f(r['per_sample_cpu'])} | {f(r['per_sample_wall'])} | {f(r['end_to_end_cpu'])} |")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"rows": rows, "info": {k: v for k, v in info.items() if k != "load_per_repeat"},
                       "blender": bpy.app.version_string}, fh, indent=1, default=lambda x: None if
                      isinstance(x, float) and math.isinf(x) else str(x))
    return 0


if __name__ == "__main__":
    sys.exit(main())
