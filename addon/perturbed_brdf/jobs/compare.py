"""``perturbed-brdf compare``: the built-in scenes rendered with every variant against classic
normal mapping, speed against error. The project's main job (``./run report``).

Two phases, each render in a worker process (bpy holds one scene per process; a crash is a
result, not the end): quality renders in parallel (``--jobs``, one thread each), then timed
renders one scene at a time with a fixed thread count, so the time ratios mean something.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

EPILOG = """\
Writes DIR/report.html (opens from disk), DIR/report.md, DIR/results.json, DIR/speed_vs_error.png,
and the images under DIR/images/. Exit 0 when the report was written (failed renders are in it),
2 on bad arguments, 3 with --strict when the machine was busy while timing (timings withheld).
"""
DEFAULT_METHODS = ("isotropic", "signed", "exact")
TIME_BUDGET_S = 240.0
QUICK_TIME_BUDGET_S = 15.0
QUICK_SINES = ("exact", "cubic")  # the exact root and the paper's headline: under a minute
#: The default report's sines: the exact square root and the paper's two cheapest approximations
#: (cubic, its headline; heron2, its fastest). Measured, the sines of one method differ in cost by
#: a few instructions in 2 400 a sample, below what a clock resolves in minutes; our own
#: approximations (lut, heron4, cubic_u, heron2_tuned, rsqrt2) are left to --sines.
DEFAULT_SINES = ("exact", "cubic", "heron2")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..core import sines
    from ..harness import scenes
    p.add_argument("--out", required=True, help="output folder (created if missing)")
    p.add_argument("--scene", nargs="+", default=list(scenes.SCENES), choices=list(scenes.SCENES), dest="scenes")
    p.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS), choices=DEFAULT_METHODS)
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
                        f"--quick {QUICK_TIME_BUDGET_S:g}); two pairs a variant are always done")
    p.add_argument("--strict", action="store_true",
                   help="refuse to publish timings taken while others (processes, hypervisor steal) used over 10 %% of the CPUs "
                        "(the report is written without them; exit 3)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="parallel quality renders (default: cores)")
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="threads of each timed render")
    p.add_argument("--resolution", type=int, nargs=2, default=None, metavar=("W", "H"),
                   help="render size (default 320 240; --quick 128 96)")
    p.add_argument("--samples", type=int, default=None, help="samples per pixel (default 16; --quick 4)")
    p.add_argument("--budget", type=float, default=0.5 / 255, help="the auto choice's error budget")
    p.add_argument("--height", metavar="FILE", help="also compare on your height map (a plane under a sun)")
    p.add_argument("--normal", metavar="FILE", help="also compare on your tangent-space normal map (OpenGL)")
    p.add_argument("--strength", type=float, default=8.0, help="bake strength for --height (default 8)")
    p.add_argument("--stall-timeout", type=float, default=STALL_TIMEOUT_S, metavar="S",
                   help=f"kill a worker that reports no progress for S seconds; its renders are recorded "
                        f"as failed (default {STALL_TIMEOUT_S:g})")
    p.add_argument("--instructions", action="store_true",
                   help="also count every variant's instructions per pixel sample with Valgrind's cachegrind, a "
                        "column beside the time (an instruction count, not time; about 70 s a variant and scene, "
                        "two at a time: narrow with --scene)")
    p.add_argument("--quick", action="store_true", help="small and fast (what the tests run)")


def plan(methods, sines) -> list[dict]:
    """The variants of every scene and exponent, reference first."""
    out = [{"name": "classic", "method": "classic", "sine_g": "exact", "sine_dg": "exact", "role": "reference"},
           {"name": "native", "method": "native", "sine_g": "", "sine_dg": "", "role": "context"}]
    for m in methods:
        for s in sines:
            out.append({"name": f"{m}/{s}", "method": m, "sine_g": s, "sine_dg": s, "role": "variant"})
        if m == "exact":  # sin dg as the map stores it: the four-channel map, and sin dg d itself
            out.append({"name": "exact/map", "method": "exact", "sine_g": "exact", "sine_dg": "map", "role": "variant"})
            out.append({"name": "exact/map cos_dxdy", "method": "exact", "sine_g": "exact", "sine_dg": "map",
                        "layout": "cos_dxdy", "role": "variant"})
    return out


class Progress:
    """One status line with an ETA for all workers together. With ``budget_s`` (the raced timing
    phase, whose sweeps are not known in advance) the ETA past ``total`` is what is left of it."""

    def __init__(self, total: int, label: str, unit: str = "renders", budget_s: float | None = None):
        self.total, self.label, self.unit, self.done = max(1, total), label, unit, 0
        self.budget_s = budget_s
        self.t0 = time.perf_counter()
        self.lock = threading.Lock()

    def step(self, n: int = 1) -> None:
        with self.lock:
            self.done += n
            el = time.perf_counter() - self.t0
            eta = max(0.0, el / self.done * (self.total - self.done)) if self.done else 0
            if self.budget_s is not None and self.done >= self.total:
                eta = max(0.0, self.budget_s - el)
            count = f"{self.done}/{self.total}" if self.done <= self.total else f"{self.done}"
            print(f"\rcompare: {self.label} {count} {self.unit}, "
                  f"{el:4.0f} s, ETA {eta:4.0f} s ", end="", file=sys.stderr, flush=True)

    def close(self) -> None:
        print(file=sys.stderr)


#: A worker that prints no progress line for this long is killed (its variants fail). Building a
#: scene (bakes included) and one render take seconds; a hung bpy process would block forever.
STALL_TIMEOUT_S = 600.0
WORKER = (sys.executable, "-m", "perturbed_brdf.jobs.compare_worker")


def _worker(task: dict, progress: Progress, *, stall_timeout: float = STALL_TIMEOUT_S,
            command: tuple[str, ...] = WORKER) -> dict:
    """Run one worker process; a crash, or no progress for ``stall_timeout`` s, marks its
    unfinished variants as failed (the worker is killed then)."""
    import queue
    tf = Path(task["result"]).with_suffix(".task.json")
    tf.write_text(json.dumps(task))
    p = subprocess.Popen([*command, str(tf)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err_lines: list[str] = []
    lines: queue.Queue = queue.Queue()

    def pump():
        for line in p.stdout:
            lines.put(line)
        lines.put(None)
    threads = [threading.Thread(target=lambda: err_lines.extend(p.stderr), daemon=True),
               threading.Thread(target=pump, daemon=True)]
    for t in threads:
        t.start()
    last, stalled = 0, False
    while True:
        try:
            line = lines.get(timeout=stall_timeout)
        except queue.Empty:
            stalled = True
            p.kill()
            break
        if line is None:
            break
        if line.startswith("PROGRESS "):
            done = int(line.split()[1])
            progress.step(done - last)
            last = done
    try:
        rc = p.wait(timeout=stall_timeout)
    except subprocess.TimeoutExpired:  # output closed but the process hangs (e.g. at exit)
        stalled = True
        p.kill()
        rc = p.wait()
    for t in threads:
        t.join(timeout=5)
    res = Path(task["result"])
    if rc == 0 and res.is_file():
        return json.loads(res.read_text())
    if stalled:
        why = f"worker made no progress for {stall_timeout:g} s and was killed"
    else:
        why = f"worker exited with status {rc}: " + "".join(err_lines[-5:]).strip()[-500:]
    from ..harness.scenes import Variant
    return {x.key: {"status": "error", "error": why} for x in Variant.all(task["exponents"], task["variants"])}


def count_instructions(specs, exps, variants, work: Path, user_map=None) -> dict:
    """Every variant's instructions per pixel sample in every scene, at the scene's first exponent
    (``harness.instructions``; the exponent does not change them): scene -> name -> record."""
    from ..harness import instructions
    from . import compare_worker
    if not instructions.valgrind():
        print(f"compare: {instructions.MISSING}", file=sys.stderr)
    tasks = {(s.name, v["name"]): compare_worker.count_task(s.name, v, exps[s.name][0], size=instructions.SIZE,
                                                            map_size=64, user_map=user_map)
             for s in specs for v in variants}
    pg = Progress(len(tasks) * 2, "counted renders (cachegrind)")
    done = instructions.many(tasks, compare_worker.COUNT_COMMAND, work=work, jobs=2, on_done=lambda k, r: pg.step(2))
    pg.close()
    out: dict = {}
    for (scene, name), r in done.items():
        out.setdefault(scene, {})[name] = r
    return out


def race_errors(spec, exps, variants, quality: dict) -> dict:
    """What racing needs from the quality renders: per exponent, each variant's RMSE against
    classic and which equal it in 8 bits, keyed as the timing worker keys them (first exponent)."""
    from ..core import imageio
    from ..harness import metrics
    from ..harness.scenes import Variant
    out: dict = {"error": {}, "identical": {}}
    for e in exps:
        ref = quality.get(Variant(e, "classic").key, {})
        if ref.get("status") != "ok":
            continue
        a = imageio.read_image(ref["path"])[0][..., :3]
        err, ident = {}, []
        for v in variants:
            r = quality.get(Variant(e, v["name"]).key, {})
            if v["role"] != "variant" or r.get("status") != "ok":
                continue
            b = imageio.read_image(r["path"])[0][..., :3]
            key = Variant(exps[0], v["name"]).key
            err[key] = metrics.rmse(a, b)
            if metrics.share_8bit_differs(a, b) == 0.0:
                ident.append(key)
        out["error"][f"{e:g}"], out["identical"][f"{e:g}"] = err, ident
    return out


def _quiet_sample(seconds: float = 1.0) -> dict:
    """What other processes use of the machine just before the timed phase (we are idle)."""
    from ..harness import timing
    meter = timing.LoadMeter()
    time.sleep(seconds)
    return meter.stop()


def run(args: argparse.Namespace) -> int:
    q = args.quick
    sines = args.sines or list(QUICK_SINES if q else DEFAULT_SINES)
    repeats = args.repeats  # None: adaptive
    budget_s = args.time_budget if args.time_budget is not None else (QUICK_TIME_BUDGET_S if q else TIME_BUDGET_S)
    res = tuple(args.resolution or ((128, 96) if q else (320, 240)))
    samples = args.samples if args.samples is not None else (4 if q else 16)
    for name, v in (("repeats", 1 if repeats is None else repeats), ("time-budget", budget_s), ("jobs", args.jobs), ("threads", args.threads), ("samples", samples),
                    ("stall-timeout", args.stall_timeout)):
        if v < 1:
            print(f"compare: --{name} must be at least 1", file=sys.stderr)
            return 2
    if min(res) < 8:
        print("compare: --resolution must be at least 8 8", file=sys.stderr)
        return 2
    user = None
    if args.height and args.normal:
        print("compare: give --height or --normal, not both", file=sys.stderr)
        return 2
    if args.height or args.normal:
        path = Path(args.height or args.normal)
        if not path.is_file():
            print(f"compare: {path} not found", file=sys.stderr)
            return 2
        user = {"path": str(path.resolve()), "kind": "height" if args.height else "normal", "strength": args.strength}
    try:
        report = compare(Path(args.out), scene_names=args.scenes, user_map=user, methods=args.methods, sines=sines,
                         exponents=args.exponents, repeats=repeats, time_budget_s=budget_s, jobs=args.jobs,
                         threads=args.threads, strict=args.strict,
                         resolution=res, samples=samples, budget=args.budget, quick=q,
                         stall_timeout=args.stall_timeout, instructions=args.instructions)
    except (OSError, ValueError, RuntimeError) as e:
        print(f"compare: {e}", file=sys.stderr)
        return 2
    failed = sum(1 for s in report["scenes"] for x in s["exponents"] for v in x["variants"] if v["status"] != "ok")
    print(f"compare: report written to {args.out}/report.html (+ report.md, results.json, speed_vs_error.png) "
          f"in {report['durations']['total_s']:.0f} s" + (f"; {failed} renders failed" if failed else ""))
    load = report["timing"]["load"]
    if load["busy"]:
        print(f"compare: the machine was busy while timing (others used up to "
              f"{100 * load['others_share_max']:.0f} % of the CPUs)"
              + ("; --strict: timings withheld" if args.strict else "; timings are not ratios of shading cost"),
              file=sys.stderr)
        if args.strict:
            return 3
    return 0


def compare(out: Path, *, scene_names, user_map=None, methods, sines, exponents, repeats: int | None,
            time_budget_s: float, jobs: int, threads: int, strict: bool = False,
            resolution, samples: int, budget: float, quick: bool, stall_timeout: float = STALL_TIMEOUT_S,
            instructions: bool = False) -> dict:
    from concurrent.futures import ThreadPoolExecutor
    from ..harness import scenes, timing
    from ..reports import compare_report

    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    variants = plan(methods, sines)
    specs = [scenes.SCENES[n] for n in scene_names] + ([scenes.get("user", user_map)] if user_map else [])
    exps = {s.name: list(exponents) if exponents else list(s.exponents[:1] if quick else s.exponents) for s in specs}
    map_size = 128 if quick else None
    with tempfile.TemporaryDirectory(prefix="pb_compare_") as tmp:
        tmp = Path(tmp)
        renders = out / "renders"
        renders.mkdir(exist_ok=True)

        def task(spec, mode, thr):
            return {"scene": spec.name, "mode": mode, "exponents": exps[spec.name], "variants": variants,
                    "out": str(renders / spec.name), "work": str(tmp / spec.name), "resolution": list(resolution),
                    "samples": samples, "threads": thr, "repeats": repeats, "map_size": map_size,
                    "time_budget_s": time_budget_s / max(1, len(specs)),
                    "result": str(tmp / f"{spec.name}_{mode}.json"), "user_map": user_map}
        for s in specs:
            (renders / s.name).mkdir(exist_ok=True)
        n_quality = sum(len(exps[s.name]) * len(variants) for s in specs)
        pg = Progress(n_quality, "quality renders")
        with ThreadPoolExecutor(max_workers=max(1, jobs)) as ex:
            quality = dict(zip([s.name for s in specs],
                               ex.map(lambda s: _worker(task(s, "quality", 1), pg, stall_timeout=stall_timeout), specs)))
        pg.close()
        t1 = time.perf_counter()
        load_before = _quiet_sample()
        n_sweeps = len(specs) * (2 * len(variants) - 1) * (repeats or timing.MIN_PAIRS)
        pg = Progress(n_sweeps, "timed", "sweeps", budget_s=time_budget_s)
        timed = {}
        for s in specs:  # one at a time, raced on the errors just measured
            t = dict(task(s, "timing", threads), errors=race_errors(s, exps[s.name], variants, quality[s.name]))
            timed[s.name] = _worker(t, pg, stall_timeout=stall_timeout)
        pg.close()
        t_timed = time.perf_counter()
        counts = count_instructions(specs, exps, variants, tmp / "count", user_map) if instructions else None
        t2 = time.perf_counter()
    report = compare_report.build(out, specs, exps, variants, quality, timed, budget=budget, load_before=load_before,
                                  strict=strict, instructions=counts,
                                  settings={"resolution": list(resolution), "samples": samples, "repeats": repeats,
                                            "time_budget_s": time_budget_s, "threads": threads, "jobs": jobs,
                                            "quick": quick, "methods": list(methods), "sines": list(sines),
                                            "budget": budget, "statistic": timing.STATISTIC,
                                            "order": timing.ORDER,
                                            "shading_system": "OSL", "device": "CPU"})
    report["durations"] = {"quality_s": round(t1 - t0, 1), "timing_s": round(t_timed - t1, 1),
                           **({"instructions_s": round(t2 - t_timed, 1)} if instructions else {}),
                           "report_s": round(time.perf_counter() - t2, 1), "total_s": round(time.perf_counter() - t0, 1)}
    compare_report.write(out, report)
    return report
