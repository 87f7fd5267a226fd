"""Instructions executed per sample, counted with Valgrind's cachegrind: a cost figure that no
busy neighbour moves (two runs agree to well under 0.1 %), beside the clock, never instead of it.

What it is: the count of machine instructions the whole process executed, so a square root, a
division and an add each count one. That is exactly where the paper's sine approximations
trade (a few multiplies for one sqrt), so the clock stays the figure for speed, and counts are
never compared across shading systems (SVM and OSL run different code at different speeds per
instruction). What it is for: relations that must hold without flakiness, in tests and reports
(a specialized node tree executes fewer instructions than the generic group; the exponent does
not change a shader's work).

How: each variant is rendered in two fresh processes under ``valgrind --tool=cachegrind
--cache-sim=no``, one thread, at ``LOW`` and ``HIGH`` samples; the difference of the two totals
over (HIGH - LOW) x pixels is the count per pixel sample, free of start-up, scene sync and
shader compilation, which both processes pay alike. The counted process is the caller's
(``jobs.bench_osl.COUNT_COMMAND``, ``jobs.compare_worker.COUNT_COMMAND``): a command that takes
a task file, builds what it names and renders it once at the task's ``samples``.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

LOW, HIGH = 4, 68  # samples of the two counted renders
SIZE = 64  # px, square: 4096 pixels, 262 144 pixel samples between the two renders
#: What the figure is, in the words every report prints beside it.
NOTE = ("An instruction count, not time: a square root or a division counts as one instruction, "
        "which is exactly where the sine approximations trade, so the clock decides their speed; "
        "never compare counts across shading systems.")
MISSING = ("instruction counts need Valgrind's cachegrind, which is not installed "
           "(Debian: apt-get install valgrind)")
TIMEOUT_S = 900.0
#: The counting tool's options, as the records name them.
TOOL_ARGS = ("--tool=cachegrind", "--cache-sim=no")
TOOL = "valgrind " + " ".join(TOOL_ARGS)


def valgrind() -> str | None:
    """The valgrind executable, or None."""
    return shutil.which("valgrind")


def total(out_file: Path) -> int:
    """The instructions (Ir) a cachegrind output file counts for the whole process."""
    text = out_file.read_text()
    m = re.search(r"^summary:\s+(\d+)", text, re.M)
    if not m:
        raise RuntimeError(f"no summary line in {out_file.name}")
    return int(m.group(1))


def count(argv: list[str], *, timeout: float = TIMEOUT_S) -> int:
    """Instructions executed by the process ``argv``, under cachegrind (no cache simulation)."""
    vg = valgrind()
    if not vg:
        raise RuntimeError(MISSING)
    with tempfile.TemporaryDirectory(prefix="pb_cg_") as tmp:
        out = Path(tmp) / "cachegrind.out"
        env = dict(os.environ, PYTHONHASHSEED="0")  # the same dict orders, the same code paths
        p = subprocess.run([vg, *TOOL_ARGS, f"--cachegrind-out-file={out}",
                            *argv], capture_output=True, text=True, timeout=timeout, env=env)
        if p.returncode != 0 or not out.is_file():
            tail = (p.stderr or p.stdout).strip().splitlines()[-3:]
            raise RuntimeError(f"counted process failed (exit {p.returncode}): {' | '.join(tail)}")
        return total(out)


def _task_file(task: dict, samples: int, work: Path) -> Path:
    f = work / f"task_{os.getpid()}_{id(task)}_{samples}.json"
    f.write_text(json.dumps(dict({k: v for k, v in task.items() if k != LOW_FROM}, samples=samples)))
    return f


def per_sample(task: dict, command: list[str], *, work: Path, jobs: int = 2) -> dict:
    """Instructions per pixel sample of the render ``task`` describes: ``command + [task file]``
    counted twice, at ``LOW`` and ``HIGH`` samples, ``jobs`` at a time."""
    return many({"task": task}, command, work=work, jobs=jobs)["task"]


#: A task's key for ``many``: count its HIGH render only, against the LOW count of the task it
#: names, which differs from it only where the count should not (the LOW process is mostly
#: start-up: importing bpy alone is 2.4 of its 3.4 billion instructions).
LOW_FROM = "low_from"


def many(tasks: dict[str, dict], command: list[str], *, work: Path, jobs: int = 2, on_done=None) -> dict[str, dict]:
    """``per_sample`` of every task, ``jobs`` counted processes at a time over all of them; a
    failure is a result (``{"error": ...}``); ``on_done(key, result)`` as each task completes."""
    if not valgrind():
        return {k: {"error": MISSING} for k in tasks}
    work.mkdir(parents=True, exist_ok=True)
    runs = [(k, n) for k, t in tasks.items() for n in ((HIGH,) if t.get(LOW_FROM) else (LOW, HIGH))]
    totals: dict[tuple[str, int], int | str] = {}
    out: dict[str, dict] = {}
    lock = threading.Lock()

    def result(key: str) -> dict | None:
        """The task's result once its counts (and the LOW it shares) are in, else None."""
        lo_key = (tasks[key].get(LOW_FROM) or key, LOW)
        lo, hi = totals.get(lo_key), totals.get((key, HIGH))
        if lo is None or hi is None:
            return None
        bad = next((x for x in (lo, hi) if isinstance(x, str)), None)
        if bad:
            return {"error": bad}
        pixels = tasks[key].get("size", SIZE) ** 2
        return {"per_sample": (hi - lo) / ((HIGH - LOW) * pixels), "total_low": lo, "total_high": hi,
                "samples": [LOW, HIGH], "pixels": pixels, "low_shared": bool(tasks[key].get(LOW_FROM))}

    def one(run):
        key, n = run
        try:
            total = count([*command, str(_task_file(tasks[key], n, work))])
        except (RuntimeError, OSError, subprocess.TimeoutExpired) as e:
            total = f"{type(e).__name__}: {e}"
        with lock:
            totals[run] = total
            for k in tasks:
                if k not in out and (r := result(k)) is not None:
                    out[k] = r
                    if on_done:
                        on_done(k, r)
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as ex:
        list(ex.map(one, runs))
    return {k: out.get(k) or {"error": "its counts did not complete"} for k in tasks}
