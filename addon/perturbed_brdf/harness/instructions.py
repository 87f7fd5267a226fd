"""Instructions executed per sample, counted with Valgrind's callgrind: a cost figure that no
busy neighbour moves (four runs agreed to 1e-5), beside the clock, never instead of it.

What it is: the count of machine instructions the renders executed, so a square root, a
division and an add each count one. That is exactly where the paper's sine approximations
trade (a few multiplies for one sqrt), so the clock stays the figure for speed, and counts are
never compared across shading systems (SVM and OSL run different code at different speeds per
instruction). What it is for: relations that must hold without flakiness, in tests and reports
(a specialized node tree executes fewer instructions than the generic group; the exponent does
not change a shader's work).

How: the variants of one task are rendered in one fresh process under ``valgrind
--tool=callgrind --instr-atstart=no``, one thread. bpy's start-up, the scene's build and a
one-sample warm-up render (shader compilation, first-use costs) run uninstrumented, at
Valgrind's bare speed: that is what makes a count cheap (importing bpy is 2.4 billion
instructions). The process then renders each variant at ``LOW`` and at ``HIGH`` samples, each
render alone instrumented and dumped (``counted_variants``, by client requests from inside the
process); the difference of the two counts over (HIGH - LOW) x pixels is the count per pixel
sample, free of the scene sync and the film, which both renders pay alike. The counted process
is the caller's (``jobs.bench_osl.COUNT_COMMAND``, ``jobs.compare_worker.COUNT_COMMAND``): a
command that takes a task file, imports bpy by ``blender.bpy_import.one_thread`` (else an idle
scheduler thread spins beside the render and its instructions are counted too: four counts of
one row spread 5.5e-4 instead of 1e-5), builds what it names and calls ``counted_variants``.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import platform
import re
import shutil
import subprocess
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from . import valgrind_request as vr

#: Samples of the two counted renders. 20, not 68 as before: on bench-osl's SVM exact/map row the
#: figure is 7665.9 against 7666.1 (3e-5), and a count takes 16 s instead of 23 s.
LOW, HIGH = 4, 20
#: Px, square: 2304 pixels, 36 864 pixel samples between the two renders. The smallest size whose
#: counts are stable to 1e-3: every row of ``./run report`` (42, three scenes) at 48 px against
#: 64 px, ratios to classic within 3.9e-4 (at 32 px the disk's native row moved by 2.7e-3); a
#: cold report's counts take 82 s after the quality renders instead of 107 s.
SIZE = 48
#: What the figure is, in the words every report prints beside it.
NOTE = ("An instruction count, not time: a square root or a division counts as one instruction, "
        "which is exactly where the sine approximations trade, so the clock decides their speed; "
        "never compare counts across shading systems.")
MISSING = ("instruction counts need Valgrind's callgrind, which is not installed "
           "(Debian: apt-get install valgrind)")
TIMEOUT_S = 900.0
#: The counting tool's options, as the records name them.
TOOL_ARGS = ("--tool=callgrind", "--instr-atstart=no")
TOOL = "valgrind " + " ".join(TOOL_ARGS)


def valgrind() -> str | None:
    """The valgrind executable, or None."""
    return shutil.which("valgrind")


def total(out_file: Path) -> int:
    """The instructions (Ir) a callgrind dump counts."""
    text = out_file.read_text()
    m = re.search(r"^(?:summary|totals):\s+(\d+)", text, re.M)
    if not m:
        raise RuntimeError(f"no summary line in {out_file.name}")
    return int(m.group(1))


def _dumped(scene, render, samples: int) -> None:
    vr.request(vr.ZERO_STATS)
    scene.cycles.samples = samples
    scene.update_tag()  # persistent data re-reads the samples only from a tagged scene
    render()
    vr.request(vr.DUMP_STATS)


def counted_variants(scene, render, shows) -> None:
    """In the counted process: the variants' renders, with one start-up, one scene (a Cycles
    scene kept between renders: persistent data) and one switch of the instrumentation for all
    (each switch discards Valgrind's translations: 25 s to make again; switched off and on
    between two renders, the second lost 7 % of its count). The first variant's warm-up runs
    uninstrumented; then for each callable of ``shows`` (which puts its variant on the scene) a
    one-sample render that takes the switch's own work (the mesh synced again), then the LOW and
    the HIGH render: three dumps a variant, ``3 i + 2`` and ``3 i + 3`` its counts. (Without the
    one-sample render the LOW render pays the switch and counts more than the HIGH one.)
    Natively (not under Valgrind) the same renders run and nothing is counted.

    The scene must drive nothing (``blender.wiring.freeze_drivers``): each render at new samples
    tags the scene, and a driven material is then synced again and its OSL shader compiled again
    (168 M instructions a render on the disk, more than its twenty samples). Where every
    variant's material is in the scene from the first (in unused slots), every shader is compiled
    in the warm-up and a switch compiles none: under the instrumentation a compile costs more
    than the variant's counted renders."""
    scene.render.use_persistent_data = True
    for i, show in enumerate(shows):
        show()
        if i == 0:
            scene.cycles.samples = 1
            scene.update_tag()
            render()
            vr.request(vr.START_INSTRUMENTATION)
        for n in (1, LOW, HIGH):
            _dumped(scene, render, n)
    vr.request(vr.STOP_INSTRUMENTATION)


#: A counted process's time limit grows by this much a variant (measured: 13 s a variant in OSL)
VARIANT_TIMEOUT_S = 120.0
#: Dumps a variant of ``counted_variants`` leaves, and which two of them are its counts.
VARIANT_DUMPS, VARIANT_COUNTED = 3, (1, 2)


def _checked(lo: int, hi: int) -> tuple[int, int]:
    """The two counts, or an error where the HIGH render cannot have rendered HIGH samples (a
    render that kept its old samples counts about as much as the LOW one). A true pair differs
    by up to HIGH / LOW times, less where a render's fixed cost dominates a cheap shader: an
    emission node material on the sphere counted 1.66 times, its fixed cost twenty samples'."""
    if hi < 1.1 * lo:
        raise RuntimeError(f"the {HIGH}-sample render counted {hi} instructions against {lo} at {LOW}: "
                           "it did not render its samples")
    return lo, hi


def count_pairs(argv: list[str], pairs: int, *, timeout: float = TIMEOUT_S) -> list[tuple[int, int]]:
    """The (LOW, HIGH) instructions of each of the ``pairs`` variants the counted process ``argv``
    renders in turn (``counted_variants``)."""
    vg = valgrind()
    if not vg:
        raise RuntimeError(MISSING)
    if not vr.supported():
        raise RuntimeError("instruction counts need x86-64 Linux (the client requests are written for it)")
    with tempfile.TemporaryDirectory(prefix="pb_cg_") as tmp:
        out = Path(tmp) / "callgrind.out"
        env = dict(os.environ, PYTHONHASHSEED="0")  # the same dict orders, the same code paths
        p = subprocess.run([vg, *TOOL_ARGS, f"--callgrind-out-file={out}", *argv],
                           capture_output=True, text=True, timeout=timeout, env=env)
        per, (lo, hi) = VARIANT_DUMPS, VARIANT_COUNTED
        files = [Path(tmp) / f"callgrind.out.{i}" for i in range(1, per * pairs + 1)]
        if p.returncode != 0 or not all(d.is_file() for d in files):
            tail = (p.stderr or p.stdout).strip().splitlines()[-3:]
            why = f"exit {p.returncode}" if p.returncode else "its renders were not dumped"
            raise RuntimeError(f"counted process failed ({why}): {' | '.join(tail)}")
        return [_checked(total(files[per * i + lo]), total(files[per * i + hi])) for i in range(pairs)]


def per_sample(lo: int, hi: int, pixels: int) -> dict:
    """A count's record: instructions per pixel sample between the LOW and the HIGH render."""
    return {"per_sample": (hi - lo) / ((HIGH - LOW) * pixels), "counts": [lo, hi], "samples": [LOW, HIGH],
            "pixels": pixels}


def environment() -> dict:
    """What a count depends on besides the project's sources and the task (a cache key's part):
    the tool and its version, Blender's version, the machine and the CPU's model and features
    (Cycles picks its kernel by them; Valgrind reports the host's)."""
    vg = valgrind()
    version = None
    if vg:
        p = subprocess.run([vg, "--version"], capture_output=True, text=True)
        version = p.stdout.strip() or None
    try:
        from importlib import metadata
        blender = metadata.version("bpy")
    except Exception:  # noqa: BLE001 - Blender's own Python: bpy is no distribution there
        blender = None
    cpu = ""
    try:
        info = Path("/proc/cpuinfo").read_text()
        cpu = "\n".join(sorted({ln for ln in info.splitlines() if ln.startswith(("model name", "flags"))}))
    except OSError:
        pass
    return {"tool": TOOL, "valgrind": version, "bpy": blender, "machine": platform.machine(),
            "cpu": hashlib.sha256(cpu.encode()).hexdigest(), "samples": [LOW, HIGH], "dumps": VARIANT_DUMPS}


def _task_file(task: dict, work: Path) -> Path:
    f = work / f"task_{os.getpid()}_{id(task)}.json"
    f.write_text(json.dumps(task))
    return f


def many_variants(tasks: dict, names: dict, command: list[str], *, work: Path, jobs: int = 2,
                  on_done=None, slots: threading.Semaphore | None = None) -> dict[str, dict[str, dict]]:
    """Instructions per pixel sample of the variants of every task's counted process (``command +
    [task file]``, ``counted_variants``), ``jobs`` processes at a time: ``names[key]`` the variants
    task ``key`` renders, in its order; returns key -> name -> ``{"per_sample", "counts", ...}``,
    every name of a failed process with its one-line error (``{"error": ...}``);
    ``on_done(key, results)`` as each task completes. With
    ``slots`` each process runs while it holds one (shared with other work), not ``jobs`` at a time."""
    if not valgrind():
        return {k: {n: {"error": MISSING} for n in names[k]} for k in tasks}

    def one(key, task_file):
        pairs = count_pairs([*command, str(task_file)], len(names[key]),
                            timeout=TIMEOUT_S + VARIANT_TIMEOUT_S * len(names[key]))
        pixels = tasks[key].get("size", SIZE) ** 2
        return {n: per_sample(lo, hi, pixels) for n, (lo, hi) in zip(names[key], pairs)}
    return _in_pool(tasks, one, lambda key, error: {n: {"error": error} for n in names[key]}, work, jobs, on_done,
                    slots)


def _in_pool(tasks: dict, one, failed, work: Path, jobs: int, on_done, slots=None) -> dict:
    """``one(key, task file)`` for every task, ``jobs`` at a time (or each holding one of
    ``slots``); a count that fails is ``failed(key, its one-line error)``; the results in the
    tasks' order."""
    work.mkdir(parents=True, exist_ok=True)
    out: dict = {}
    lock = threading.Lock()

    def run(key):
        try:
            with slots or contextlib.nullcontext():
                r = one(key, _task_file(tasks[key], work))
        except (RuntimeError, OSError, subprocess.TimeoutExpired) as e:
            r = failed(key, f"{type(e).__name__}: {e}")
        with lock:
            out[key] = r
            if on_done:
                on_done(key, r)
    with ThreadPoolExecutor(max_workers=len(tasks) if slots else max(1, jobs)) as ex:
        list(ex.map(run, tasks))
    return {k: out[k] for k in tasks}
