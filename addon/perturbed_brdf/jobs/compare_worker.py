"""One comparison worker: builds one scene in its own bpy process and renders its variants.

``python -m perturbed_brdf.jobs.compare_worker TASK.json`` (started by ``compare``). Modes:
``quality`` renders each variant once to EXR; ``count`` renders one variant once (for
``harness.instructions``, under cachegrind); ``timing`` measures each variant by the timing
protocol (``harness.timing``: sweeps over three sample counts on the wall and CPU clocks, in
bracketed pairs with classic), a fixed number of pairs or raced within a time budget on the
errors the quality phase measured, and records the load. Timing is done at the scene's first
exponent only: the exponent is a parameter of the same shader and does not change its cost
(``tests/test_instructions.py`` counts it). A failed variant is recorded with its error; the
others go on. Progress lines: ``PROGRESS done total`` (the total is an estimate when raced).
"""
from __future__ import annotations

import json
import sys
import traceback
from pathlib import Path


def count_task(scene: str, variant: dict, exponent: float, *, size: int, map_size: int,
               user_map: dict | None = None) -> dict:
    """The task of one counted render (``harness.instructions``): ``variant`` (a row of
    ``compare.plan``) in a built-in scene, rendered once on one thread at the task's samples."""
    return {"mode": "count", "scene": scene, "variant": variant, "exponent": exponent, "size": size,
            "map_size": map_size, "user_map": user_map}


#: The counted process: this worker with a ``count`` task.
COUNT_COMMAND = [sys.executable, "-m", "perturbed_brdf.jobs.compare_worker"]


def _count(task: dict) -> int:
    import bpy
    import tempfile
    from ..harness import scene_build as sb, scenes
    spec = scenes.get(task["scene"], task.get("user_map"))
    with tempfile.TemporaryDirectory(prefix="pb_count_") as tmp:
        h = sb.build(spec, Path(tmp), resolution=(task["size"], task["size"]), samples=task["samples"], threads=1,
                     map_size=task["map_size"])
        v, e = task["variant"], task["exponent"]
        if v["method"] == "native":
            sb.use(h, sb.add_native(h, "counted", e), True)
        else:
            sb.use(h, sb.add_variant(h, "counted", v["method"], v["sine_g"], v["sine_dg"], e, v.get("layout")), False)
        bpy.ops.render.render()
    return 0


def main(task_file: str) -> int:
    task = json.loads(Path(task_file).read_text())
    from ..blender import runtime  # noqa: F401 - bpy's paths first
    import bpy
    if task["mode"] == "count":
        return _count(task)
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
    timed = task["mode"] == "timing"
    for x in scenes.Variant.all(task["exponents"][:1] if timed else task["exponents"], task["variants"]):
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
    scene = h["scene"]
    done = 0
    if task["mode"] == "quality":
        keys = list(mats)
        total = len(keys)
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
        keys = list(mats)  # the first exponent's variants: see the module's docstring
        ref = scenes.Variant(task["exponents"][0], "classic").key
        if ref not in mats:  # nothing to pair with: every variant says why
            keys = []
            for key in mats:
                results[key] = {"status": "error", "error": "the reference (classic) could not be built"}
        pairs = task.get("repeats")
        total = max(1, (2 * len(keys) - 1) * (pairs or timing.MIN_PAIRS))  # raced: more

        def measure_one(key, warm_up):
            sb.use(h, *mats[key])
            return sc.sweep(scene, warm_up)

        def step():
            nonlocal done
            done += 1
            print(f"PROGRESS {done} {total}", flush=True)
        errs = task.get("errors")
        errors = timing.Errors({q: e for q, e in errs["error"].items()},
                               {q: set(v) for q, v in errs["identical"].items()}) if errs else None
        ms, info = timing.run_pairs(keys, measure_one, lambda k: ref, budget_s=task.get("time_budget_s"),
                                    pairs=pairs, errors=errors, on_step=step)
        for key, why in info.pop("failed").items():
            results[key] = {"status": "error", "error": why}
        for key in keys:
            if results[key]["status"] == "ok":
                results[key]["measurements"] = [m.to_json() for m in ms[key]]
        results["_timing"] = dict(info, exponent=task["exponents"][0])
    atomic_write_text(Path(task["result"]), json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
