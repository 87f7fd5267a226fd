"""One comparison worker: builds one scene in its own bpy process and renders its variants.

``python -m perturbed_brdf.jobs.compare_worker TASK.json`` (started by ``compare``). Modes:
``quality`` renders each variant once to EXR; ``timing`` measures each variant by the timing
protocol (``harness.timing``: interleaved repeats, warm-up, low- and high-sample renders on the
wall and CPU clocks), a fixed number of repeats or adaptively within a time budget, and records
the load. A failed variant is recorded with its error; the others go on. Progress lines:
``PROGRESS done total`` (the total is an estimate when the repeats are adaptive).
"""
from __future__ import annotations

import json
import sys
import traceback
from pathlib import Path


def main(task_file: str) -> int:
    task = json.loads(Path(task_file).read_text())
    from ..blender import runtime  # noqa: F401 - bpy's paths first
    import bpy
    from ..harness import scene as sc, scene_build as sb
    from ..harness import scenes, timing
    from ..core.io_atomic import atomic_write_text

    spec = scenes.get(task["scene"], task.get("user_map"))
    out = Path(task["out"])
    results: dict[str, dict] = {}
    h = sb.build(spec, Path(task["work"]), resolution=tuple(task["resolution"]), samples=task["samples"],
                 threads=task["threads"], map_size=task.get("map_size"))
    mats = {}
    by_name = {v["name"]: v for v in task["variants"]}
    stems = {}
    for x in scenes.Variant.all(task["exponents"], task["variants"]):
        key, e, v = x.key, x.exponent, by_name[x.name]
        stems[key] = x.stem
        try:
            if v["method"] == "native":
                mats[key] = (sb.add_native(h, key, e), True)
            else:
                mats[key] = (sb.add_variant(h, key, v["method"], v["sine_g"], v["sine_dg"], e, v.get("layout")),
                             False)
            results[key] = {"status": "ok"}
        except Exception as ex:  # noqa: BLE001 - one variant's failure is a result, not the end
            results[key] = {"status": "error", "error": f"{type(ex).__name__}: {ex}"}
    keys = [k for k in mats]
    scene = h["scene"]
    total = len(keys) * (task.get("repeats") or timing.MIN_REPEATS if task["mode"] == "timing" else 1)
    done = 0
    if task["mode"] == "quality":
        for key in keys:
            try:
                sb.use(h, *mats[key])
                path = out / f"{stems[key]}.exr"
                scene.render.filepath = str(path)
                bpy.ops.render.render(write_still=True)
                results[key]["path"] = str(path)
            except Exception as ex:  # noqa: BLE001
                results[key] = {"status": "error", "error": f"{type(ex).__name__}: {ex}",
                                "trace": traceback.format_exc(limit=3)}
            done += 1
            print(f"PROGRESS {done} {total}", flush=True)
    else:
        def measure_one(key, warm_up):
            sb.use(h, *mats[key])
            return sc.measure(scene, warm_up)

        def step():
            nonlocal done
            done += 1
            print(f"PROGRESS {done} {total}", flush=True)
        ms, info = timing.run_repeats(keys, measure_one, lambda k: f"{k.split('/')[0]}/classic",
                                      budget_s=task.get("time_budget_s"), repeats=task.get("repeats"),
                                      on_step=step)
        for key, why in info.pop("failed").items():
            results[key] = {"status": "error", "error": why}
        for key in keys:
            if results[key]["status"] == "ok":
                results[key]["measurements"] = [m.to_json() for m in ms[key]]
        results["_timing"] = info
    atomic_write_text(Path(task["result"]), json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
