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


def per_sample(task: dict, command: list[str], *, work: Path, jobs: int = 2) -> dict:
    """Instructions per pixel sample of the render ``task`` describes: ``command + [task file]``
    counted twice, at ``LOW`` and ``HIGH`` samples, ``jobs`` at a time."""
    work.mkdir(parents=True, exist_ok=True)
    files = []
    for n in (LOW, HIGH):
        f = work / f"task_{os.getpid()}_{id(task)}_{n}.json"
        f.write_text(json.dumps(dict(task, samples=n)))
        files.append(f)
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as ex:
        lo, hi = ex.map(lambda f: count([*command, str(f)]), files)
    pixels = task.get("size", SIZE) ** 2
    return {"per_sample": (hi - lo) / ((HIGH - LOW) * pixels), "total_low": lo, "total_high": hi,
            "samples": [LOW, HIGH], "pixels": pixels}


def many(tasks: dict[str, dict], command: list[str], *, work: Path, jobs: int = 2, on_done=None) -> dict[str, dict]:
    """``per_sample`` of every task, ``jobs`` counted processes at a time; a failure is a result
    (``{"error": ...}``)."""
    out: dict[str, dict] = {}
    if not valgrind():
        return {k: {"error": MISSING} for k in tasks}

    def one(item):
        key, task = item
        try:
            r = per_sample(task, command, work=work, jobs=1)
        except (RuntimeError, OSError, subprocess.TimeoutExpired) as e:
            r = {"error": f"{type(e).__name__}: {e}"}
        if on_done:
            on_done(key, r)
        return key, r
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as ex:
        out.update(ex.map(one, tasks.items()))
    return out
