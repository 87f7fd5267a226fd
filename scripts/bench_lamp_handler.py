#!/usr/bin/env python3
"""What the lamp handler costs per depsgraph update in a big scene.

  .venv/bin/python scripts/bench_lamp_handler.py [--objects 10000] [--materials 30] [--rounds 40]

Builds a scene of ``--objects`` mesh objects, ``--materials`` of them with a wired Perturbed
BRDF material (node backend, through the add-on's operators, wired to a sun and a point lamp),
then times what a user does between two redraws, each step followed by
``view_layer.update()`` (which runs the depsgraph handlers, in background mode too):

* drag a mesh, drag a lamp (each step of a drag; transform only),
* change a lamp's power (a driver follows it; nothing to re-wire),
* change a lamp's type (the wiring must be rebuilt: the handler's real work).

For each it gives the handler's own time (``lamp_sync``'s depsgraph handler, timed around
its call) and the whole update with and without the handler, interleaved, as the median and
the 10th-90th percentiles over ``--rounds`` steps. Prints a Markdown table; ``--json FILE``
writes the numbers too.
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import time


def build(n_objects: int, n_materials: int, out: str):
    import bpy
    import numpy as np

    import perturbed_brdf
    from perturbed_brdf.harness import scene as sc
    perturbed_brdf.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    s = scene.perturbed_brdf
    y, x = (np.mgrid[0:32, 0:32] + 0.5) / 32
    s.source_kind, s.image, s.source = "IMAGE", sc.float_image("h", np.sin(6 * x * y)[..., None]), "height"
    s.output_dir, s.backend = out, "nodes"
    assert bpy.ops.perturbed_brdf.bake_offset_map() == {"FINISHED"}
    bpy.ops.mesh.primitive_plane_add(size=0.5)
    proto = bpy.context.active_object
    coll = scene.collection
    objs = [proto]
    side = math.ceil(math.sqrt(n_objects))
    for i in range(1, n_objects):
        o = bpy.data.objects.new(f"Obj{i:05d}", proto.data if i >= n_materials else proto.data.copy())
        o.location = (i % side, i // side, 0.0)
        coll.objects.link(o)
        objs.append(o)
    bpy.ops.object.light_add(type="SUN", rotation=(0.4, 0.2, 0.0))
    sun = bpy.context.active_object
    bpy.ops.object.light_add(type="POINT", location=(3.0, 2.0, 4.0))
    point = bpy.context.active_object
    for o in objs[:n_materials]:
        assert bpy.ops.perturbed_brdf.create_material(object_name=o.name) == {"FINISHED"}
        assert bpy.ops.perturbed_brdf.wire_lights(object_name=o.name, lights=f"{sun.name},{point.name}") == {"FINISHED"}
    bpy.context.view_layer.update()
    return objs, sun, point


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, max(0, round(q * (len(xs) - 1))))]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--objects", type=int, default=10000)
    ap.add_argument("--materials", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=40)
    ap.add_argument("--json", help="also write the numbers to this file")
    a = ap.parse_args(argv)
    import bpy

    from perturbed_brdf.blender import lamp_sync, runtime
    runtime.setup()
    with tempfile.TemporaryDirectory() as out:
        objs, sun, point = build(a.objects, a.materials, out)
        handler_ms: list[float] = []

        @bpy.app.handlers.persistent
        def timed(scene, depsgraph=None):
            t0 = time.perf_counter()
            lamp_sync._on_update(scene, depsgraph)
            handler_ms.append(1e3 * (time.perf_counter() - t0))

        post = bpy.app.handlers.depsgraph_update_post

        lamp_sync.unregister()  # the add-on's own handler, replaced by the timed one
        lamp_sync.sync()  # what the add-on's handler had seen (unregister forgets it)

        def handler(on: bool) -> None:
            while timed in post:
                post.remove(timed)
            if on:
                post.append(timed)
        vl = bpy.context.view_layer
        mesh = objs[len(objs) // 2]
        state = {"k": 0}

        def step_mesh():
            state["k"] += 1
            mesh.location.x += 0.01 * (1 if state["k"] % 2 else -1)

        def step_lamp():
            state["k"] += 1
            sun.rotation_euler.x += 0.01 * (1 if state["k"] % 2 else -1)

        def step_power():
            state["k"] += 1
            point.data.energy = 30.0 + state["k"] % 2

        def step_type():
            state["k"] += 1
            point.data.type = "SPOT" if point.data.type == "POINT" else "POINT"
        cases = {"drag a mesh": step_mesh, "drag a lamp": step_lamp, "change a lamp's power": step_power,
                 "change a lamp's type (re-wires)": step_type}
        rows = {}
        for name, step in cases.items():
            rounds = a.rounds if "type" not in name else max(4, a.rounds // 8)
            with_h, without, own = [], [], []
            for r in range(rounds):
                for on in ((True, False) if r % 2 == 0 else (False, True)):  # ABBA: drift cancels
                    handler(on)
                    handler_ms.clear()
                    step()
                    t0 = time.perf_counter()
                    vl.update()
                    dt = 1e3 * (time.perf_counter() - t0)
                    (with_h if on else without).append(dt)
                    if on:
                        own.append(sum(handler_ms))
            rows[name] = {k: {"median_ms": statistics.median(v), "p10_ms": pct(v, 0.1), "p90_ms": pct(v, 0.9)}
                          for k, v in (("handler", own), ("update_with", with_h), ("update_without", without))}
            rows[name]["rounds"] = rounds
        handler(False)
    meta = {"objects": a.objects, "materials": a.materials, "blender": bpy.app.version_string}
    print(f"Blender {meta['blender']}, {a.objects} objects, {a.materials} wired materials (2 lamps each); "
          "ms per depsgraph update, median [p10, p90]:\n")
    print("| step | the handler | the update with it | without it |")
    print("|---|---|---|---|")

    def f(d):
        return f"{d['median_ms']:.3f} [{d['p10_ms']:.3f}, {d['p90_ms']:.3f}]"
    for name, r in rows.items():
        print(f"| {name} | {f(r['handler'])} | {f(r['update_with'])} | {f(r['update_without'])} |")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"meta": meta, "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
