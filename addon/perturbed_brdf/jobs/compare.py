"""``perturbed-brdf compare``: the built-in scenes rendered with every variant against classic
normal mapping, speed against error. The project's main job (``./run report``).

Two phases, each render in a worker process (bpy holds one scene per process; a crash is a
result, not the end): quality renders in parallel (``--jobs``, one thread each), then timed
renders one scene at a time with a fixed thread count, so the time ratios mean something. The
quality phase also renders the truth (``reports.truth``: classic in Cycles on the packed map at
many samples, two seeds); ``--engine eevee`` renders the rows in EEVEE, ``--maps file`` leaves
the maps to OSL's mip-mapping texture system.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
import threading
from dataclasses import dataclass
from pathlib import Path

from ..harness.tune import DEFAULT_BUDGET_DB as TUNE_BUDGET_DB, DEFAULT_BUDGET_LEVELS as TUNE_BUDGET_LEVELS, SPACES
from ..core.bake import DEFAULT_STRENGTH
from . import compare_counts, compare_scene, refusal
from .refusal import Refused
from ..harness.scenes import ENGINES
from ..reports.truth import FIRST_FACTOR, TRUTH_FACTOR
from .runner import (DEFAULT_METHODS, DEFAULT_SINES, QUICK_SINES, QUICK_TIME_BUDGET_S, STALL_TIMEOUT_S,  # noqa: F401
                     TIME_BUDGET_S, WORKER, Progress, budget_split, finish, plan, quiet_sample, race_errors,
                     run_worker)

_worker = run_worker  # the name the tests have used


EPILOG = """\
Writes DIR/report.html (opens from disk), DIR/report.md, DIR/results.json, DIR/speed_vs_error.png,
and the images under DIR/images/ (the linear renders under DIR/renders/); with --scene-file --tune
also DIR/tuned.blend. Exit 0 when every row rendered; 1 when a render failed (the report is
written, and each failed row is one line); 2 on bad arguments, an input that cannot be read or a
scene file that cannot be compared (one line, nothing written); 3 with --strict when the
machine was busy while timing (timings withheld).

examples:
  perturbed-brdf compare --out out                                  (the built-in scenes)
  perturbed-brdf compare --scene-file scene.blend --tune --out out/mine
  perturbed-brdf compare --scene-file asset.glb --camera Cam --resolution 640x360 --out out/asset
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..core import sines
    from ..harness import scenes
    p.add_argument("--out", default="out/compare", help="output folder (created if missing; default out/compare)")
    p.add_argument("--scene", nargs="+", default=list(scenes.SCENES), choices=list(scenes.SCENES), dest="scenes",
                   help="the built-in scenes to compare (default: all)")
    p.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS), choices=DEFAULT_METHODS,
                   help="the methods to compare against classic (default: all)")
    p.add_argument("--sines", nargs="+", default=None, choices=sines.SINE_NAMES,
                   help="sine approximations (default: " + " ".join(DEFAULT_SINES) + "; --quick: "
                        + " ".join(QUICK_SINES) + ")")
    p.add_argument("--exponents", nargs="+", type=float, default=None,
                   help="Blinn-Phong exponents (default: each scene's own)")
    p.add_argument("--repeats", type=int, default=None, metavar="PAIRS",
                   help="a fixed number of timed pairs per variant (default: raced: 2 each, then more for the "
                        "variants whose place on the front is still open, within --time-budget)")
    p.add_argument("--time-budget", type=float, default=None, metavar="S",
                   help=f"seconds for the timed phase, all scenes together (default {TIME_BUDGET_S:g}; "
                        f"--quick {QUICK_TIME_BUDGET_S:g}; --scene-file {compare_scene.TIME_BUDGET_S:g}); two pairs a "
                        "variant are always done")
    p.add_argument("--strict", action="store_true",
                   help="refuse to publish timings taken while others (processes, hypervisor steal) used over 10 %% of the CPUs "
                        "(the report is written without them; exit 3)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="parallel quality renders (default: cores)")
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="threads of each timed render")
    p.add_argument("--resolution", nargs="+", default=None, metavar="W H",
                   help="render size, as W H or WxH (default 320 240, --quick 128 96; with --scene-file the "
                        "file's own, --quick 128 px wide)")
    p.add_argument("--samples", type=int, default=None, help="samples per pixel (default 16; --quick 4)")
    p.add_argument("--budget", type=float, default=None,
                   help="the error budget: on the built-in scenes auto's max abs error (default 0.5/255); with "
                        "--scene-file --tune in --budget-space's unit: 8-bit levels at the 99th percentile "
                        f"(display, default {TUNE_BUDGET_LEVELS:g}) or a PSNR in dB (linear, default {TUNE_BUDGET_DB:g})")
    p.add_argument("--height", metavar="FILE", help="also compare on your height map (a plane under a sun)")
    p.add_argument("--normal", metavar="FILE", help="also compare on your tangent-space normal map (OpenGL)")
    p.add_argument("--strength", type=float, default=DEFAULT_STRENGTH,
                   help=f"bake strength for --height (default {DEFAULT_STRENGTH:g}, as the bake's)")
    p.add_argument("--stall-timeout", type=float, default=STALL_TIMEOUT_S, metavar="S",
                   help=f"kill a worker that reports no progress for S seconds; its renders are recorded "
                        f"as failed (default {STALL_TIMEOUT_S:g})")
    p.add_argument("--instructions", action=argparse.BooleanOptionalAction, default=None,
                   help="count every row's instructions per pixel sample with Valgrind's callgrind, a column "
                        "beside the clock (an instruction count, not time; one counted process a scene, "
                        "cached by content: a warm run counts nothing). Default: on in Cycles OSL and SVM, "
                        "off with --quick; EEVEE renders on the GPU and is never counted")
    p.add_argument("--engine", choices=ENGINES, default="cycles",
                   help="render the rows in Cycles OSL (the CPU), EEVEE (node materials: the auto backend's "
                        "choice there; EEVEE's shadows on where the scene can cast one, ray tracing off) or "
                        "Cycles SVM (node materials with Cycles' own shadows: the shader program of every GPU, "
                        "run on the CPU); the truth renders in Cycles OSL either way. With --scene-file: every "
                        "row in that engine (EEVEE with the file's own EEVEE settings: shadows, ray tracing as "
                        "saved; native in SVM is the file's own Cycles SVM render)")
    p.add_argument("--device", choices=("cpu", "gpu"), default="cpu",
                   help="with --engine svm: render the rows on the CPU or on a GPU Blender finds (OptiX, CUDA, "
                        "HIP, Metal, oneAPI: the first it finds); without one, refused before anything renders. The "
                        "truth renders on the CPU either way")
    p.add_argument("--no-shadows", action="store_true",
                   help="with --engine eevee or svm and a built-in scene: no shadows, as before they reached the "
                        "node materials (EEVEE's shadow maps off; in SVM the lamp casts none, so the node materials "
                        "keep their emission surface)")
    p.add_argument("--maps", choices=("packed", "file"), default="packed",
                   help="packed maps (Cycles reads them texel by texel) or files (OSL's texture system "
                        "mip-maps them by ray differentials); the truth reads a packed map either way")
    p.add_argument("--variants", nargs="+", metavar="NAME",
                   help="only these variants (with classic and native), e.g. 'exact/map cos_dxdy renormalize'")
    p.add_argument("--truth-samples", type=int, default=None, metavar="S",
                   help=f"the most samples of the truth (default {TRUTH_FACTOR} x --samples; 0: no truth). It is "
                        f"rendered in rounds, {FIRST_FACTOR} x --samples first, more only while its criterion "
                        f"needs them, and cached")
    p.add_argument("--no-cache", action="store_true",
                   help="render the truth and count the instructions afresh, neither reading nor writing the "
                        "cache (in the user's cache folder, or $PERTURBED_BRDF_CACHE)")
    p.add_argument("--filtered", action="store_true",
                   help="also the variants that know the map was filtered (default: only where the maps are: "
                        "--engine eevee or --maps file); Cycles' bilinear reads shorten normals between texels too")
    p.add_argument("--no-timing", action="store_true",
                   help="errors only: skip the timed phase (the report has no time columns)")
    p.add_argument("--quick", action="store_true", help="small and fast (what the tests run)")
    p.add_argument("--dry-run", action="store_true",
                   help="check every option and input, say what would be compared, and stop (nothing written)")
    f = p.add_argument_group("your scene file", "compare on your own .blend, .glb or .gltf: its camera, lamps "
                                                "and materials (every material the converter can convert)")
    f.add_argument("--scene-file", metavar="FILE", help="the scene file (replaces --scene, --height, --normal)")
    f.add_argument("--camera", metavar="NAME", help="the camera to render (default: the scene's)")
    f.add_argument("--frame", type=int, metavar="N", help="the frame to render (default: the file's current one)")
    f.add_argument("--tune", action="store_true",
                   help="per material the cheapest variant within --budget of classic on its own pixels; "
                        "renders the tuned scene and writes DIR/tuned.blend (never the input)")
    f.add_argument("--budget-space", choices=SPACES, default=None,
                   help="where --budget is measured: display (default), the image as the file shows it, after "
                        "its view transform and look, in 8-bit levels; linear, the render's values, PSNR in dB "
                        "(a glossy highlight far above 1 then dominates what the display clips)")


def parse_resolution(values) -> tuple[int, int] | None:
    """``--resolution``'s W H or WxH; ``ValueError`` with the one-line reason."""
    if not values:
        return None
    parts = values[0].lower().split("x") if len(values) == 1 else values
    try:
        w, h = (int(x) for x in parts)
    except ValueError:
        raise ValueError(f"--resolution takes W H or WxH, not {' '.join(values)!r}") from None
    if min(w, h) < 8:
        raise ValueError("--resolution must be at least 8 8")
    return w, h


def _check_counts(args: argparse.Namespace, repeats, budget_s: float, samples: int, truth: int) -> None:
    if truth < 0:
        raise Refused("--truth-samples must be at least 0")
    for name, v in (("repeats", 1 if repeats is None else repeats), ("time-budget", budget_s), ("jobs", args.jobs),
                    ("threads", args.threads), ("samples", samples), ("stall-timeout", args.stall_timeout)):
        if not v >= 1:  # NaN too
            raise Refused(f"--{name} must be at least 1")


def _check_device(args: argparse.Namespace) -> None:
    if args.device != "gpu":
        return
    if args.engine != "svm":
        raise Refused("--device gpu renders Cycles SVM: give --engine svm (OSL runs on a GPU only with OptiX, "
                      "without shadows; EEVEE uses the GPU it was started on)")
    from .runner import gpu_probe
    if not gpu_probe():
        raise Refused("--device gpu: Blender finds no GPU here (OptiX, CUDA, HIP, Metal, oneAPI); nothing rendered")


def _check_built_in(args: argparse.Namespace) -> dict | None:
    """The options only the built-in scenes take, and the user's map (checked: a readable image,
    a strength the bake takes); returns the user map's record or None."""
    for name in ("camera", "frame", "tune", "budget_space"):
        if getattr(args, name) not in (None, False):
            raise Refused(f"--{name.replace('_', '-')} needs --scene-file")
    if args.no_shadows and args.engine == "cycles":
        raise Refused("--no-shadows is for --engine eevee or svm (Cycles' OSL traces its own shadow rays)")
    if args.engine == "eevee" and args.instructions:
        raise Refused("--instructions counts Cycles' renders on the CPU; not with --engine eevee")
    if args.height and args.normal:
        raise Refused("give --height or --normal, not both")
    if not (args.height or args.normal):
        return None
    from ..core.bake import BakeOptions
    from ..core.imageio import ImageError
    try:
        BakeOptions(source="height", strength=args.strength).validate()
    except ImageError as e:
        raise Refused(f"--strength: {e}") from None
    path = refusal.image_file(args.height or args.normal)
    return {"path": str(path.resolve()), "kind": "height" if args.height else "normal", "strength": args.strength}


def settings(args: argparse.Namespace, scene_checked: bool = True) -> Settings | dict:
    """The run's settings from its command line, checked: ``Settings`` for the built-in scenes,
    the keyword arguments of ``compare_scene.run`` with ``--scene-file`` (whose first bytes are
    read unless ``scene_checked`` is False: ``batch`` checks its options once, for every file)."""
    q = args.quick
    sines = args.sines or list(QUICK_SINES if q else DEFAULT_SINES)
    repeats = args.repeats  # None: adaptive
    budget_s = args.time_budget if args.time_budget is not None else (QUICK_TIME_BUDGET_S if q else TIME_BUDGET_S)
    try:
        res = parse_resolution(args.resolution)
    except ValueError as e:
        raise Refused(str(e)) from None
    samples = args.samples if args.samples is not None else (4 if q else 16)
    truth = args.truth_samples if args.truth_samples is not None else TRUTH_FACTOR * samples
    _check_counts(args, repeats, budget_s, samples, truth)
    _check_device(args)
    if args.scene_file:
        if args.time_budget is None and not q:
            budget_s = compare_scene.TIME_BUDGET_S
        return compare_scene.check(args, sines=sines, repeats=repeats, budget_s=budget_s, resolution=res,
                                   samples=samples, scene_checked=scene_checked)
    user = _check_built_in(args)
    res = res or ((128, 96) if q else (320, 240))
    budget = args.budget if args.budget is not None else 0.5 / 255
    st = Settings(scene_names=list(args.scenes), user_map=user, methods=list(args.methods), sines=list(sines),
                  exponents=args.exponents, repeats=repeats, time_budget_s=budget_s, jobs=args.jobs,
                  threads=args.threads, strict=args.strict, resolution=tuple(res), samples=samples, budget=budget,
                  quick=q, stall_timeout=args.stall_timeout, engine=args.engine,
                  instructions=(not q and args.engine != "eevee") if args.instructions is None else args.instructions,
                  maps=args.maps, only=args.variants, truth_samples=truth, timed_phase=not args.no_timing,
                  filtered=args.filtered, shadows=not args.no_shadows, device=args.device)
    try:  # an unknown --variants name, now rather than after the renders
        st.variants()
    except ValueError as e:
        raise Refused(str(e)) from None
    return st


def _what_would_run(st) -> str:
    if isinstance(st, dict):
        n = len(plan(st["methods"], st["sines"]))
        return (f"would compare {st['src']} in {st['engine']}: {n} rows per material"
                + (", tuned" if st["tune"] else "") + ("" if st["timed_phase"] else ", without timing"))
    n = len(st.variants())
    user = f" and your {st.user_map['kind']} map {st.user_map['path']}" if st.user_map else ""
    return (f"would compare {', '.join(st.scene_names)}{user} in {st.engine} at {st.resolution[0]}x{st.resolution[1]}, "
            f"{st.samples} spp: {n} rows a scene and exponent" + ("" if st.timed_phase else ", without timing")
            + (", instructions counted (rows in the cache are not counted again)" if st.instructions else ""))


def run(args: argparse.Namespace) -> int:
    """Check every argument (``Refused``: one line, exit 2, nothing written), compare, report;
    exit 1 when a render failed (each named)."""
    st = settings(args)
    refusal.writable_folder(args.out)  # here, not in settings: batch checks its --job-args there
    if args.dry_run:
        print(f"compare: {_what_would_run(st)}; --dry-run: nothing rendered or written")
        return 0
    if args.no_cache:  # the workers inherit it
        from ..harness import cache
        os.environ[cache.ENV_OFF] = "1"
    if isinstance(st, dict):
        return compare_scene.run(args, st)
    with refusal.new_folder(Path(args.out)):
        try:
            report = compare(Path(args.out), st)
        except (ValueError, RuntimeError) as e:
            raise Refused(str(e)) from None
    return finish(report, Path(args.out), args.strict)


@dataclass(frozen=True)
class Settings:
    """One comparison's settings, from the command line (``run``) to the workers' tasks and the
    report's record."""
    scene_names: list
    methods: list
    sines: list
    resolution: tuple
    samples: int
    budget: float
    quick: bool
    time_budget_s: float
    jobs: int
    threads: int
    user_map: dict | None = None
    exponents: list | None = None
    repeats: int | None = None
    strict: bool = False
    stall_timeout: float = STALL_TIMEOUT_S
    instructions: bool = False
    engine: str = "cycles"
    maps: str = "packed"
    only: list | None = None
    truth_samples: int = 0
    timed_phase: bool = True
    filtered: bool = False
    shadows: bool = True  # EEVEE's (Cycles' OSL traces its own)
    device: str = "cpu"  # where Cycles SVM renders the rows (the truth: the CPU)

    @property
    def filters(self) -> bool:
        """Whether the renderer mip-maps the maps (EEVEE, OSL's file textures)."""
        return self.engine == "eevee" or self.maps == "file"

    def variants(self) -> list[dict]:
        """The rows of every scene and exponent (``runner.plan``); ``ValueError`` for an unknown
        ``only`` name."""
        return plan(self.methods, self.sines, filtered=self.filters or self.filtered, only=self.only, auto_row=True)

    def record(self) -> dict:
        """The settings as the report records them."""
        from ..harness import scenes, timing
        return {"resolution": list(self.resolution), "samples": self.samples, "repeats": self.repeats,
                "time_budget_s": self.time_budget_s, "threads": self.threads, "jobs": self.jobs,
                "quick": self.quick, "methods": list(self.methods), "sines": list(self.sines),
                "budget": self.budget, "statistic": timing.STATISTIC, "order": timing.ORDER,
                "shading_system": scenes.ENGINE_SHADING[self.engine],
                "engine": self.engine, "maps": self.maps, "filters": self.filters,
                "truth_samples": self.truth_samples, "timed": self.timed_phase, "device": self.device.upper(),
                "eevee_shadows": self.engine == "eevee" and self.shadows,
                **({"shadows": self.shadows} if self.engine == "svm" else {})}


class _AfterQuality:
    """One of ``slots`` for a counted process, taken only once all ``n`` quality tasks have taken
    theirs (each releases ``started`` once), so that the quality renders start first."""

    def __init__(self, slots, started, n: int):
        self.slots, self.started, self.n = slots, started, n
        self.lock, self.waited = threading.Lock(), False

    def __enter__(self):
        with self.lock:
            if not self.waited:
                for _ in range(self.n):
                    self.started.acquire()
                self.waited = True
        self.slots.acquire()

    def __exit__(self, *exc):
        self.slots.release()


def _counted(specs, exps, variants, work: Path, st: Settings, slots) -> tuple[dict, float]:
    """Every row's instruction count (``compare_counts``) and when they were all in."""
    counts = compare_counts.count(specs, exps, variants, work, user_map=st.user_map, engine=st.engine,
                                  shadows=st.shadows, slots=slots)
    return counts, time.perf_counter()


def compare(out: Path, st: Settings) -> dict:
    """The comparison's two phases and its report (see the module's docstring)."""
    from concurrent.futures import ThreadPoolExecutor
    from ..harness import scenes, timing
    from ..reports import compare_report

    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    variants = st.variants()
    specs = [scenes.SCENES[n] for n in st.scene_names] + ([scenes.get("user", st.user_map)] if st.user_map else [])
    exps = {s.name: list(st.exponents) if st.exponents else list(s.exponents[:1] if st.quick else s.exponents)
            for s in specs}
    with tempfile.TemporaryDirectory(prefix="pb_compare_") as tmp:
        tmp = Path(tmp)
        renders = out / "renders"
        renders.mkdir(exist_ok=True)

        def task(spec, mode, thr):
            return {"scene": spec.name, "mode": mode, "exponents": exps[spec.name], "variants": variants,
                    "out": str(renders / spec.name), "work": str(tmp / spec.name), "resolution": list(st.resolution),
                    "samples": st.samples, "threads": thr, "repeats": st.repeats,
                    "map_size": 128 if st.quick else None, "time_budget_s": st.time_budget_s / max(1, len(specs)),
                    "result": str(tmp / f"{spec.name}_{mode}.json"), "user_map": st.user_map,
                    "engine": st.engine, "shadows": st.shadows, "maps": st.maps, "device": st.device,
                    "truth_samples": st.truth_samples if mode == "quality" else 0,
                    # EEVEE's frames cost seconds: --quick keeps to its budget there, pairs or none
                    "hard_budget": st.quick and st.engine == "eevee"}
        for s in specs:
            (renders / s.name).mkdir(exist_ok=True)
        n_quality = sum(len(exps[s.name]) * (len(variants) + (2 if st.truth_samples else 0)) for s in specs)
        pg = Progress(n_quality, "quality renders")
        # the counts share the quality phase's processes (``jobs`` at a time): they fill the cores
        # its last scenes leave idle, and both are done before the timing phase wants a quiet machine
        slots = threading.BoundedSemaphore(max(1, st.jobs))
        started = threading.Semaphore(0)  # one release a quality task that holds its slot

        def quality_of(s):
            with slots:
                started.release()
                return run_worker(task(s, "quality", 1), pg, stall_timeout=st.stall_timeout)
        with ThreadPoolExecutor(max_workers=len(specs) + 1) as ex:
            counted = (ex.submit(_counted, specs, exps, variants, tmp / "count", st,
                                 _AfterQuality(slots, started, len(specs))) if st.instructions else None)
            quality = dict(zip([s.name for s in specs], ex.map(quality_of, specs)))
            t1 = time.perf_counter()
            counts, t_counted = counted.result() if counted else (None, t1)
        pg.close()
        load_before = quiet_sample()
        n_sweeps = len(specs) * (2 * len(variants) - 1) * (st.repeats or timing.MIN_PAIRS)
        pg = Progress(n_sweeps, "timed", "sweeps", budget_s=st.time_budget_s)
        timed = {s.name: {} for s in specs}
        shares = budget_split(st.time_budget_s, quality, exps)
        for s in specs if st.timed_phase else ():  # one at a time, raced on the errors just measured
            t = dict(task(s, "timing", st.threads), errors=race_errors(s, exps[s.name], variants, quality[s.name]),
                     time_budget_s=shares[s.name])
            timed[s.name] = run_worker(t, pg, stall_timeout=st.stall_timeout)
        pg.close()
        t2 = time.perf_counter()
    report = compare_report.build(out, specs, exps, variants, quality, timed, budget=st.budget,
                                  load_before=load_before, strict=st.strict, instructions=counts,
                                  settings=st.record())
    t_quiet = max(t1, t_counted)  # the timing phase starts once both are done
    report["durations"] = {"quality_s": round(t1 - t0, 1), "timing_s": round(t2 - t_quiet, 1),
                           **({"instructions_s": round(t_counted - t0, 1),
                               "instructions_after_quality_s": round(t_quiet - t1, 1)} if st.instructions else {}),
                           "report_s": round(time.perf_counter() - t2, 1), "total_s": round(time.perf_counter() - t0, 1)}
    compare_report.write(out, report)
    return report
