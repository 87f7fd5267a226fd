"""One batch task, as a Dask worker runs it: the existing job on one input, its result a dict.

A bake runs in the worker itself (numpy and OpenImageIO, no Blender), through the same
``bake_file`` the ``bake`` command calls. Convert and compare need Blender, which is not
thread-safe and keeps state between files: each runs as its own ``perturbed-brdf`` process, a
fresh Blender per task, that dies with its worker (``batch_child``). Every output is written
atomically: a task that is killed leaves its old output or none, and hidden temporaries that
the next run removes (``clean``).

A task never raises for a bad input: its result is ``ok: False`` with a one-line reason, so one
bad file stops nothing. It raises only when the machinery fails (Dask retries those).
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

from ..core.io_atomic import atomic_write_text, temp_folder_beside, temporaries_of
from .batch_plan import STAGING, Task


class _TimedOut(Exception):
    pass


def job_parser(kind: str) -> argparse.ArgumentParser:
    """The job's own parser (no abbreviations: a batch checks its options exactly)."""
    from . import bake, compare, convert
    p = argparse.ArgumentParser(prog=f"perturbed-brdf {kind}", allow_abbrev=False, add_help=False)
    {"bake": bake, "convert": convert, "compare": compare}[kind].add_arguments(p)
    return p


def run(task: Task, job_args: list[str], timeout_s: float) -> dict:
    """Do one task; the result: ok, message (one line), seconds, and the job's details."""
    t0 = time.perf_counter()
    if not task.src.is_file():
        res = {"ok": False, "message": f"{task.src}: not found"}
    elif task.kind == "bake":
        res = _bake(task, job_args, timeout_s)
    else:
        res = _blender_job(task, job_args, timeout_s)
    return {"input": str(task.src), "output": str(task.out), **res,
            "seconds": round(time.perf_counter() - t0, 3)}


def _bake(task: Task, job_args: list[str], timeout_s: float) -> dict:
    from ..core.bake import bake_file
    from ..core.imageio import ImageError
    from . import bake
    args = job_parser("bake").parse_args([str(task.src), "-o", str(task.out), *job_args])
    opts = bake.options(args)
    why = bake._skip_reason(task.src, args.source)
    if why:
        return {"ok": False, "message": why}
    deadline = time.monotonic() + timeout_s

    def progress(_fraction):
        if time.monotonic() > deadline:
            raise _TimedOut

    try:
        bake._check_plan([(task.src, task.out, None)], force=True)  # never a file that is not ours
        r = bake_file(task.src, task.out, opts, None, progress)
    except ImageError as e:
        return {"ok": False, "message": str(e)}
    except _TimedOut:
        return {"ok": False, "message": f"{task.src}: timed out after {timeout_s:g} s"}
    except MemoryError:
        return {"ok": False, "message": f"{task.src}: out of memory"}
    except OSError as e:
        return {"ok": False, "message": f"{task.src}: {e.strerror or e}"}
    detail = {k: v for k, v in asdict(r).items() if k in ("width", "height", "warnings")}
    return {"ok": True, "message": f"{task.src.name} -> {task.out.name} ({r.width}x{r.height})",
            "detail": {**detail, "layout": opts.layout, "format": task.out.suffix.lstrip(".")}}


def _command(task: Task, job_args: list[str], work: Path) -> tuple[list[str], Path]:
    """The job's command line, and where its output appears before it is put in place."""
    child = [sys.executable, "-m", "perturbed_brdf.jobs.batch_child", str(os.getpid())]
    if task.kind == "convert":
        return child + ["convert", str(task.src), "-o", str(task.out), "--maps", str(task.extra),
                        "--json", str(work / "record.json"), "--force", *job_args], task.out
    stage = temp_folder_beside(task.out, STAGING.format(stem=task.stem))
    return child + ["compare", "--scene-file", str(task.src), "--out", str(stage), *job_args], stage


def _reason(proc: subprocess.CompletedProcess) -> str:
    """The job's own one line (its last on stderr, else stdout), or its exit status."""
    for text in (proc.stderr, proc.stdout):
        lines = [ln.strip() for ln in (text or "").replace("\r", "\n").splitlines() if ln.strip()]
        if lines:
            return lines[-1]
    return f"exit status {proc.returncode}"


def _blender_job(task: Task, job_args: list[str], timeout_s: float) -> dict:
    if task.kind == "compare" and task.out.exists() and not is_compare_report(task.out):
        return {"ok": False, "message": f"{task.out}: exists and is not a compare report of ours; "
                                        f"refusing to replace it"}
    with tempfile.TemporaryDirectory(prefix="pb_batch_") as work:
        work = Path(work)
        cmd, made = _command(task, job_args, work)
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s,
                                  stdin=subprocess.DEVNULL, env=child_environment())
        except subprocess.TimeoutExpired:  # run() killed it
            clean(task)
            return {"ok": False, "message": f"{task.src}: timed out after {timeout_s:g} s"}
        if proc.returncode != 0:
            clean(task)
            return {"ok": False, "message": _reason(proc), "exit_status": proc.returncode}
        if task.kind == "convert":
            return {"ok": True, "message": _reason(proc),
                    "detail": json.loads((work / "record.json").read_text(encoding="utf-8"))}
    _put_in_place(made, task.out)
    return {"ok": True, "message": f"{task.src.name}: report in {task.out}", "detail": compare_detail(task.out)}


def child_environment() -> dict:
    """The worker's environment less what a Dask nanny set for its own process (one OpenMP
    thread, aggressive malloc trimming: measured 16 % slower compares): a task's Blender runs as
    the serial command would."""
    env = dict(os.environ)
    try:
        import dask
        nanny = dask.config.get("distributed.nanny.pre-spawn-environ", default={}) or {}
    except ImportError:
        nanny = {}
    for k, v in nanny.items():
        if env.get(k) == str(v):
            del env[k]
    return env


def is_compare_report(folder: Path) -> bool:
    """Whether ``folder`` is a report that compare wrote (results.json with its scenes)."""
    try:
        return "scenes" in json.loads((folder / "results.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False


def _put_in_place(stage: Path, final: Path) -> None:
    """Rename the staged report onto its place; an earlier report is replaced only once the new
    one is complete. The report's own record of where it was written follows it."""
    results = stage / "results.json"
    text = results.read_text(encoding="utf-8").replace(json.dumps(str(stage))[1:-1], json.dumps(str(final))[1:-1])
    atomic_write_text(results, text)
    old = None
    if final.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{final.name}.old-", dir=final.parent))
        os.rename(final, old / final.name)
    os.rename(stage, final)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def compare_detail(folder: Path) -> dict:
    """What the library report shows of one compare: per material and variant its display and
    linear error against classic, and the tuned choice when there was one."""
    r = json.loads((folder / "results.json").read_text(encoding="utf-8"))
    per = {}
    for variant, mats in (r.get("per_material") or {}).items():
        for mat, m in mats.items():
            per.setdefault(mat, {})[variant] = {"psnr_db": m.get("psnr_db"),
                                                "levels_p99": (m.get("display") or {}).get("levels_p99")}
    tuned = r.get("tuned") or {}
    timed = any((v.get("timing") or {}) for s in r.get("scenes", []) for e in s.get("exponents", [])
                for v in e.get("variants", []))
    return {"per_material": per, "choice": tuned.get("choice"), "budget": tuned.get("budget"),
            "budget_space": tuned.get("budget_space"), "timed": timed}


def clean(task: Task) -> None:
    """What a killed or failed task of ours left: hidden temporaries beside its outputs, and a
    compare's staging folders. Never a finished output."""
    for tmp in temporaries_of(task.out):
        with contextlib.suppress(OSError):
            tmp.unlink()
    if task.extra is not None and task.extra.is_dir():
        for tmp in task.extra.glob(".*"):
            with contextlib.suppress(OSError):
                tmp.unlink()
    for stage in task.out.parent.glob(STAGING.format(stem=task.stem) + "*"):
        shutil.rmtree(stage, ignore_errors=True)
    for old in task.out.parent.glob(f".{task.out.name}.old-*"):
        shutil.rmtree(old, ignore_errors=True)
