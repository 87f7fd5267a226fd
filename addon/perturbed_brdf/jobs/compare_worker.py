"""One comparison worker: builds one scene in its own bpy process and renders its variants.

``python -m perturbed_brdf.jobs.compare_worker TASK.json`` (started by ``compare``). Modes:
``quality`` renders each variant once to EXR; ``count`` renders the variants it names in turn for
their instruction counts (``harness.instructions.counted_variants``, under callgrind; one scene,
one start-up); ``timing`` measures each
variant by the timing protocol (``harness.timing``: sweeps over three sample counts on the wall
and CPU clocks, in bracketed pairs with classic), a fixed number of pairs or raced within a time budget on the
errors the quality phase measured, and records the load. Timing is done at the scene's first
exponent only: the exponent is a parameter of the same shader and does not change its cost
(``tests/test_instructions.py`` counts it). A failed variant is recorded with its error; the
others go on. Progress lines: ``PROGRESS done total`` (the total is an estimate when raced).

A task with ``scene_file`` is a user's scene (``compare_scene``): the quality phase opens it,
converts its materials for every variant and saves them as the task's variants file, which the
timing phase and the ``tune`` mode (the chosen twins kept, saved, rendered once) open instead.
"""
from __future__ import annotations

import json
import sys
import time
import traceback
from pathlib import Path


def count_task(scene: str, variants: list[dict], exponent: float, *, size: int, map_size: int,
               user_map: dict | None = None, engine: str = "cycles", shadows: bool = True) -> dict:
    """The task of one counted process (``harness.instructions.counted_variants``): ``variants``
    (rows of ``compare.plan``) in turn in one built-in scene, their counted renders on one
    thread, in Cycles ``engine`` (OSL or SVM)."""
    return {"mode": "count", "scene": scene, "variants": list(variants), "exponent": exponent, "size": size,
            "map_size": map_size, "user_map": user_map, "engine": engine, "shadows": shadows}


#: The counted process: this worker with a ``count`` task.
COUNT_COMMAND = [sys.executable, "-m", "perturbed_brdf.jobs.compare_worker"]


def _count(task: dict) -> int:
    import bpy
    import tempfile
    from ..blender import wiring
    from ..harness import instructions, scene_build as sb, scenes
    spec = scenes.get(task["scene"], task.get("user_map"))
    e, engine = task["exponent"], task.get("engine", "cycles")
    with tempfile.TemporaryDirectory(prefix="pb_count_") as tmp:
        h = sb.build(spec, Path(tmp), resolution=(task["size"], task["size"]), samples=1, threads=1,
                     map_size=task["map_size"])
        shadows = task.get("shadows", True)
        sb.cast_shadows(h, engine, shadows)
        _footprint_once()

        def make(i: int, v: dict):  # as the quality and timing phases build it (``_builtin``)
            if v["method"] == "native":
                return sb.add_native(h, f"counted {i}", e), True
            return sb.add_variant(h, f"counted {i}", v["method"], v["sine_g"], v["sine_dg"], e, v.get("layout"),
                                  backend=scenes.ENGINE_BACKEND[engine], filtered=v.get("filtered", "none")), False
        made = [make(i, v) for i, v in enumerate(task["variants"])]
        for m, _ in made:
            # An OSL row's radiance is an emission closure, so Cycles takes every face it shades
            # for a lamp: on the sphere (9 216 triangles) a light tree over them, rebuilt in every
            # render, was 327 M of a LOW render's 440 M instructions. None of them lights another
            # face here (one object, nothing beside it), so none is sampled as a lamp: the counts
            # per sample change by 1e-4, and a 3-row sphere process took 39 s instead of 92 s.
            m.cycles.emission_sampling = "NONE"

        slots = [m for m, n in made if not n]

        def show(mat, native: bool):
            def put():
                me = h["object"].data
                if native or list(me.materials) != slots:
                    sb.use(h, mat if native else slots[0], native, engine, shadows)
                    if not native:  # every row's material in a slot: each shader compiled once, in
                        for m in slots[1:]:  # the uninstrumented warm-up, none in a counted render
                            me.materials.append(m)
                if not native:  # the faces take the row's slot
                    me.polygons.foreach_set("material_index", [slots.index(mat)] * len(me.polygons))
                    me.update()
                wiring.freeze_drivers(me.materials)
            return put
        instructions.counted_variants(h["scene"], bpy.ops.render.render, [show(m, n) for m, n in made])
    return 0


def _footprint_once() -> None:
    """In the counted process, Create Material's footprint of the map in the camera's view measured
    once for each object and map size: every row's is the same figure here (nothing moves between
    rows), and under Valgrind the sphere's 13 measures took 15 s of its 73 s process."""
    import functools
    from ..blender import filtering
    measure, memo = filtering.texels_per_pixel, {}

    @functools.wraps(measure)
    def once(ob, scene, image):
        key = (ob.name, scene.name, tuple(image.size) if image is not None else None)
        if key not in memo:
            memo[key] = measure(ob, scene, image)
        return dict(memo[key])
    filtering.texels_per_pixel = once


def _builtin(task: dict) -> dict:
    """A built-in scene built, one material per variant: the stage the loops render. In the
    quality mode with ``truth_samples`` also the truth's material per exponent."""
    from ..harness import scene_build as sb, scenes
    spec = scenes.get(task["scene"], task.get("user_map"))
    engine = task.get("engine", "cycles")
    backend = scenes.ENGINE_BACKEND[engine]  # the auto backend's choice for the engine
    h = sb.build(spec, Path(task["work"]), resolution=tuple(task["resolution"]), samples=task["samples"],
                 threads=task["threads"], map_size=task.get("map_size"), pack=task.get("maps", "packed") == "packed")
    sb.cast_shadows(h, engine, task.get("shadows", True))
    if task.get("device") == "gpu":  # the rows; the truth renders on the CPU (scene_build.render_truth)
        from ..blender import runtime
        runtime.use_gpu(h["scene"])
    by_name = {v["name"]: v for v in task["variants"]}
    timed = task["mode"] == "timing"
    uses, results = {}, {}
    for x in scenes.Variant.all(task["exponents"][:1] if timed else task["exponents"], task["variants"]):
        key, e, v = x.key, x.exponent, by_name[x.name]
        try:
            if v["method"] == "native":
                mat, native = sb.add_native(h, key, e), True
            else:
                mat, native = sb.add_variant(h, key, v["method"], v["sine_g"], v["sine_dg"], e, v.get("layout"),
                                             backend=backend, filtered=v.get("filtered", "none")), False
            uses[key] = (lambda m=mat, n=native: sb.use(h, m, n, engine, task.get("shadows", True)))
            results[key] = {"status": "ok"}
        except Exception as ex:  # noqa: BLE001 - one variant's failure is a result, not the end
            results[key] = {"status": "error", "error": f"{type(ex).__name__}: {ex}"}
    truths = {}
    if not timed:  # how far the camera minifies the map: what the auto choice reads
        from ..blender import baking, filtering
        results["_footprint"] = filtering.texels_per_pixel(h["object"], h["scene"], h["maps"]["cos_sin_tilt"])
        results["_neighbours"] = baking.map_neighbours(h["maps"]["cos_sin_tilt"])
    if not timed and task.get("truth_samples"):
        for e in task["exponents"]:
            mat = sb.add_truth(h, e)
            truths[f"{e:g}"] = {"render": (lambda renders, m, mat=mat: sb.render_truth(h, mat, renders, m)),
                                "key": (lambda mat=mat, e=e: _truth_key(h["scene"], mat, task, e))}
    return {"scene": h["scene"], "uses": uses, "results": results, "record": {}, "truths": truths}


def prepared(task: dict) -> dict:
    """``harness.scene_file.prepare``'s arguments from a scene-file task (every phase renders alike)."""
    return dict({k: task.get(k) for k in ("camera", "frame", "resolution", "width", "max_pixels", "samples", "threads")},
                engine=task.get("engine", "cycles"))


def _scene_file(task: dict) -> dict:
    """A user's scene file (``harness.scene_file``): in the quality phase opened and converted
    for every variant, then saved as the variants file the later phases open (no second bake)."""
    from ..blender import runtime
    from ..harness import scene_file as sf, scenes
    scene = sf.open_scene(Path(task["scene_file"]))
    sf.ensure_registered()
    sf.camera_object(scene, task.get("camera"))  # before the conversion's minutes, not after
    record = {}
    if task["mode"] == "quality":
        record = sf.convert_all(scene, task["variants"], Path(task["work"]) / "maps", task.get("engine", "cycles"))
        runtime.save_copy(Path(task["variants_file"]), compress=False)
        twins = record["twins"]
    else:
        twins = task["twins"]
    # the file's own shading system for native (its own Cycles SVM render with --engine svm)
    native_osl = bool(scene.cycles.shading_system) and task.get("engine", "cycles") != "svm"
    twins_osl = scenes.osl_rows(task.get("engine", "cycles"))
    record["prepared"] = sf.prepare(scene, **prepared(task))
    if task.get("device") == "gpu":
        record["prepared"]["device"] = runtime.use_gpu(scene)
    uses, results = {}, {}
    failed = record.get("failed", task.get("failed", {}))

    def use(chosen, osl):  # osl: Cycles' shading system for this row (EEVEE has none)
        sf.show(scene, chosen)
        scene.cycles.shading_system = osl
    for x in scenes.Variant.all(task["exponents"][:1], task["variants"]):
        v = x.name
        if not record.get("converted", True):
            continue  # nothing converted: nothing to compare (the job says why)
        if v in failed:
            results[x.key] = {"status": "error", "error": failed[v]}
        elif v == "native" and task["mode"] == "timing":
            results[x.key] = {"status": "ok"}  # context, not a variant: not timed on a scene file
        elif v == "native":
            uses[x.key] = (lambda: use({}, native_osl))
            results[x.key] = {"status": "ok"}
        elif v in twins:
            uses[x.key] = (lambda t=twins[v]: use(t, twins_osl))
            results[x.key] = {"status": "ok"}
    view = record["prepared"]["view"]
    return {"scene": scene, "uses": uses, "results": results, "record": record,
            "display": lambda path: sf.save_display(scene, view, path)}


def _truth_key(scene, mat, task: dict, exponent: float) -> dict | None:
    """What the truth's image depends on (``harness.digest``), or None where it is not cached."""
    from ..harness import cache, digest
    if not cache.enabled():
        return None
    user = task.get("user_map") if task["scene"] == "user" else None  # the one scene built from it
    return {"scene": digest.scene_parts(scene, mat), **cache.source_parts(), "exponent": exponent,
            "spec": task["scene"], "user_map": user, "user_map_bytes": Path(user["path"]).read_bytes() if user else None}


def _quality(stage: dict, task: dict, stems: dict) -> None:
    import bpy
    out, results, scene = Path(task["out"]), stage["results"], stage["scene"]
    keys = list(stage["uses"])
    truths = stage.get("truths", {})
    total = len(keys) + 2 * len(truths)
    for done, key in enumerate(keys, 1):
        try:
            stage["uses"][key]()
            path = out / f"{stems[key]}.exr"
            scene.render.filepath = str(path)
            t0 = time.perf_counter()
            bpy.ops.render.render(write_still=True)
            results[key].update(path=str(path), render_s=round(time.perf_counter() - t0, 4))
            if stage.get("display"):  # a scene file: also the image its own view shows
                stage["display"](out / f"{stems[key]}.display.png")
                results[key]["display"] = str(out / f"{stems[key]}.display.png")
        except Exception as ex:  # noqa: BLE001
            results[key] = {"status": "error", "error": f"{type(ex).__name__}: {ex}",
                            "trace": traceback.format_exc(limit=3)}
        print(f"PROGRESS {done} {total}", flush=True)
    done = len(keys)
    for e, t in truths.items():
        _truth(t, e, task, results, [Path(results[k]["path"]) for k in keys
                                     if k.startswith(f"{e}/") and results[k].get("path")])
        done += 2
        print(f"PROGRESS {done} {total}", flush=True)


def _truth(t: dict, e: str, task: dict, results: dict, rows: list[Path]) -> None:
    """One exponent's truth, in rounds against its rows (``jobs.truth_rounds``), into ``results``."""
    from . import truth_rounds
    try:
        entry = truth_rounds.render(t["render"], t["key"](), rows, Path(task["out"]), f"{e}__truth",
                                    task["samples"], task["truth_samples"])
        results.setdefault("_truth", {})[e] = dict(entry, engine="cycles",
                                                   shading="OSL, classic, packed normal map (no mip-maps)")
    except Exception as ex:  # noqa: BLE001 - the rows stand without their truth
        results.setdefault("_truth", {})[e] = {"error": f"{type(ex).__name__}: {ex}"}


def _timing(stage: dict, task: dict) -> None:
    from ..harness import scene as sc, scenes, timing
    results, scene = stage["results"], stage["scene"]
    keys = list(stage["uses"])  # the first exponent's variants: see the module's docstring
    ref = scenes.Variant(task["exponents"][0], "classic").key
    if ref not in stage["uses"]:  # nothing to pair with: every variant says why
        keys = []
        for key in stage["uses"]:
            results[key] = {"status": "error", "error": "the reference (classic) could not be built"}
    pairs = task.get("repeats")
    total = max(1, (2 * len(keys) - 1) * (pairs or timing.MIN_PAIRS))  # raced: more
    done = 0

    def measure_one(key, warm_up):
        stage["uses"][key]()
        return sc.sweep(scene, warm_up)

    def step():
        nonlocal done
        done += 1
        print(f"PROGRESS {done} {total}", flush=True)
    hard = bool(task.get("hard_budget")) and pairs is None and task.get("time_budget_s") is not None
    budget = task.get("time_budget_s")
    if task.get("engine") == "eevee":  # under a hard budget, at most a third of it
        t0 = time.perf_counter()
        _first_frames(stage, keys, budget / 3 if hard else None)
        if hard:
            budget = max(0.0, budget - (time.perf_counter() - t0))
    errs = task.get("errors")
    errors = timing.Errors({q: e for q, e in errs["error"].items()},
                           {q: set(v) for q, v in errs["identical"].items()}) if errs else None
    ms, info = timing.run_pairs(keys, measure_one, lambda k: ref, budget_s=budget,
                                pairs=pairs, errors=errors, on_step=step, hard_budget=hard)
    for key, why in info.pop("failed").items():
        results[key] = {"status": "error", "error": why}
    for key in keys:
        if results[key]["status"] == "ok":
            results[key]["measurements"] = [m.to_json() for m in ms[key]]
    results["_timing"] = dict(info, exponent=task["exponents"][0])


def _first_frames(stage: dict, keys, budget_s: float | None = None) -> None:
    """EEVEE compiles a material's shaders on its first frame: each variant's first two frames
    at the scene's samples, timed apart (``frames_s``), before the protocol's sweeps, which
    time later frames only. With ``budget_s``, the reference (the first key) and then the
    variants while the budget lasts."""
    import bpy
    from ..harness import timing
    t0 = timing.clocks()[0]
    for i, key in enumerate(keys):
        if budget_s is not None and i and timing.clocks()[0] - t0 > budget_s:
            break
        stage["uses"][key]()
        times = []
        for _ in range(2):
            w0, _c = timing.clocks()
            bpy.ops.render.render()
            times.append(round(timing.clocks()[0] - w0, 4))
        stage["results"][key]["frames_s"] = times


#: The scene property of a tuned file that records each material's choice and its rule (JSON).
TUNE_RECORD = "perturbed_brdf_tuned"


def _tune(task: dict) -> dict:
    """The tuned scene: the variants file with each material's chosen twin only, saved as
    ``task["tuned_file"]`` before any render setting changes, then rendered once."""
    import bpy
    from ..blender import runtime
    from ..core.io_atomic import atomic_path
    from ..harness import scene_file as sf
    scene = sf.open_scene(Path(task["scene_file"]))
    sf.ensure_registered()
    chosen = {m: task["twins"][v][m] for m, v in task["choice"].items() if v in task["twins"]}
    sf.keep_only(scene, chosen)
    # the tuned file's own record of what was chosen per material and the rule that decided it
    scene[TUNE_RECORD] = json.dumps(task.get("rules", {}), sort_keys=True)
    with atomic_path(Path(task["tuned_file"])) as tmp:
        runtime.save_copy(tmp)
    view = sf.prepare(scene, **prepared(task))["view"]
    scene.cycles.shading_system = True  # the twins' OSL in Cycles (no matter in EEVEE)
    path = Path(task["out"]) / "tuned.exr"
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    sf.save_display(scene, view, path.with_suffix(".display.png"))
    print("PROGRESS 1 1", flush=True)
    return {"status": "ok", "path": str(path), "display": str(path.with_suffix(".display.png")),
            "tuned_file": task["tuned_file"], "materials": chosen}


def main(task_file: str) -> int:
    task = json.loads(Path(task_file).read_text())
    if task.get("threads", 1) == 1:  # quality, counts, one-thread timing: no idle worker beside it
        from ..blender import bpy_import
        bpy_import.one_thread()
    from ..blender import runtime  # noqa: F401 - bpy's paths first
    import bpy  # noqa: F401
    if task["mode"] == "count":
        return _count(task)
    from ..harness import scenes
    from ..core.io_atomic import atomic_write_text
    if task["mode"] == "tune":
        atomic_write_text(Path(task["result"]), json.dumps(_tune(task), indent=1))
        return 0
    if task.get("scene_file"):
        from ..harness.scene_file import SceneFileError
        try:
            stage = _scene_file(task)
        except SceneFileError as e:  # the user's file or option: one line for the job to give
            atomic_write_text(Path(task["result"]), json.dumps({"_error": str(e)}))
            return 0
    else:
        stage = _builtin(task)
    timed = task["mode"] == "timing"
    stems = {x.key: x.stem for x in scenes.Variant.all(task["exponents"][:1] if timed else task["exponents"],
                                                       task["variants"])}
    if timed:
        _timing(stage, task)
        if task.get("scene_file"):
            stage["results"]["_timing"]["resolution"] = stage["record"]["prepared"]["resolution"]
    else:
        _quality(stage, task, stems)
    results = stage["results"]
    if task.get("scene_file") and not timed:
        from ..harness import scene_file as sf
        rec = stage["record"]
        rec["material_names"] = {str(k): n for k, n in
                                 sf.material_ids(stage["scene"], Path(task["out"]) / "material_ids.exr").items()}
        rec["material_ids"] = str(Path(task["out"]) / "material_ids.exr")
        rec["lamps"] = sf.lamp_notes(stage["scene"], next(iter(rec["twins"].values()), {}))
        results["_scene"] = rec
    atomic_write_text(Path(task["result"]), json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
