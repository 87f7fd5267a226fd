"""One batch task, as a Dask worker runs it: the existing job on each input of a chunk.

A bake runs in the worker itself (numpy and OpenImageIO, no Blender), through the same
``bake_file`` the ``bake`` command calls. Convert and compare need Blender, which is not
thread-safe and keeps state between files: each runs as its own ``perturbed-brdf`` process, a
fresh Blender per task, that dies with its worker (``batch_child``). Every output is written
atomically: a task that is killed leaves its old output or none, and hidden temporaries that
the next run removes (``clean``).

The worker reads each input's bytes for its key (``batch_keys``), not the client: an input whose
key is its last success's and whose output is there is reported unchanged and not done again.

A task never raises for a bad input: its result is ``ok: False`` with a one-line reason, so one
bad file stops nothing. It raises only when the machinery fails (Dask retries those). A batch
that is cancelled sets a Dask ``Event``: a running task stops its Blender or its bake, removes
what it had begun, and reports the input not done (``cancelled``).
"""
from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

from ..core.io_atomic import atomic_write_text, temp_folder_beside
from . import batch_keys, refusal
from .batch_plan import STAGING, Task


class _TimedOut(Exception):
    pass


class _Stopped(Exception):
    pass


#: How often a running task asks whether its batch was cancelled (a round trip to the scheduler).
POLL_S = 0.5
#: How long a job told to end (SIGTERM: its own clean-up runs, its temporary folders go) has
#: before it is killed. Killed at once, a compare left its scene's copy behind (28 MB).
END_GRACE_S = 10.0


class Cancel:
    """Whether the batch that sent a task was cancelled: its Dask ``Event``, asked at most every
    ``POLL_S``. A task run outside Dask (no name) is never cancelled."""

    def __init__(self, name: str | None):
        self.name, self._asked, self._set = name, float("-inf"), False

    def __call__(self) -> bool:
        now = time.monotonic()
        if self.name and not self._set and now - self._asked >= POLL_S:
            self._asked = now
            try:
                from distributed import Event
                self._set = Event(self.name).is_set()
            except Exception:  # noqa: BLE001 - no scheduler to ask: go on; a result it cannot take is done again
                pass
        return self._set


CANCELLED = {"ok": False, "cancelled": True, "message": "cancelled before it finished"}


def run_chunk(chunk: list[Task], job_args: list[str], timeout_s: float, settings: str,
              priors: list[str | None], cancel: str | None = None) -> list[dict]:
    """Each task of a chunk, in order: its record entry (``batch_record``): key, files, result;
    ``unchanged`` instead of a result when the key read is ``prior``'s (its last success) and
    the output is still there. Once the batch is cancelled, the rest are ``cancelled``."""
    stop = Cancel(cancel)
    entries = []
    for task, prior in zip(chunk, priors):
        if stop():
            entries.append({"result": dict(CANCELLED, input=str(task.src))})
            continue
        files = batch_keys.dependencies(task.src)
        stats = batch_keys.stat(files)  # before reading: a file changed meanwhile is read again next run
        key = batch_keys.content_key(files, settings)
        if key is not None and key == prior and task.out.exists():
            entries.append({"key": key, "files": stats, "unchanged": True})
        else:
            entries.append({"key": key, "files": stats, "result": run(task, job_args, timeout_s, stop)})
    return entries


@functools.lru_cache(maxsize=None)
def job_parser(kind: str) -> argparse.ArgumentParser:
    """The job's own parser (no abbreviations: a batch checks its options exactly)."""
    from . import bake, compare, convert
    p = argparse.ArgumentParser(prog=f"perturbed-brdf {kind}", allow_abbrev=False, add_help=False)
    {"bake": bake, "convert": convert, "compare": compare}[kind].add_arguments(p)
    return p


def run(task: Task, job_args: list[str], timeout_s: float, stop=lambda: False) -> dict:
    """Do one task; the result: ok, message (one line), seconds, and the job's details.
    ``stop``: whether to give up (the batch was cancelled); the result is then ``cancelled``."""
    t0 = time.perf_counter()
    if not task.src.is_file():
        res = {"ok": False, "message": f"{task.src}: not found"}
    elif task.kind == "bake":
        res = _bake(task, job_args, timeout_s, stop)
    else:
        res = _blender_job(task, job_args, timeout_s, stop)
    return {"input": str(task.src), "output": str(task.out), **res,
            "seconds": round(time.perf_counter() - t0, 3)}


@functools.lru_cache(maxsize=None)
def _one_thread() -> None:
    """OpenImageIO and OpenEXR on this worker's own thread: a worker runs one task at a time on
    one core, and their pools, fighting the other workers' for the same cores, made a library of
    10 000 small maps 28 % slower (35.2 s against 27.4 s; the same bytes). OpenEXR's pool is off
    (-1, not 1: one pool thread still hands every block over, 3.8 against 2.9 ms a 64² map)."""
    import OpenImageIO as oiio
    oiio.attribute("threads", 1)
    oiio.attribute("exr_threads", -1)


@functools.lru_cache(maxsize=4)
def _bake_options(job_args: tuple[str, ...]):
    """(--from, the bake's options) from --job-args, read once a worker (a chunk's maps share them)."""
    from . import bake
    args = job_parser("bake").parse_args(["IN", "-o", "OUT", *job_args])
    return args.source, bake.options(args)


def _bake(task: Task, job_args: list[str], timeout_s: float, stop) -> dict:
    from ..core.bake import bake_file
    from ..core.imageio import ImageError
    from . import bake
    _one_thread()
    source, opts = _bake_options(tuple(job_args))
    why = bake._skip_reason(task.src, source)
    if why:
        return {"ok": False, "message": why}
    deadline = time.monotonic() + timeout_s

    def progress(_fraction):
        if time.monotonic() > deadline:
            raise _TimedOut
        if stop():
            raise _Stopped

    try:
        bake._check_plan([(task.src, task.out, None)], force=True)  # never a file that is not ours
        r = bake_file(task.src, task.out, opts, None, progress)
    except ImageError as e:
        return {"ok": False, "message": str(e)}
    except _TimedOut:
        return {"ok": False, "message": f"{task.src}: timed out after {timeout_s:g} s"}
    except _Stopped:
        return dict(CANCELLED)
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


def _blender_job(task: Task, job_args: list[str], timeout_s: float, stop) -> dict:
    if task.kind == "compare" and task.out.exists() and not is_compare_report(task.out):
        return {"ok": False, "message": f"{task.out}: exists and is not a compare report of ours; "
                                        f"refusing to replace it"}
    with tempfile.TemporaryDirectory(prefix="pb_batch_") as work:
        work = Path(work)
        cmd, made = _command(task, job_args, work)
        try:
            proc = _run_child(cmd, timeout_s, stop)
        except subprocess.TimeoutExpired:  # _run_child killed it
            clean(task)
            return {"ok": False, "message": f"{task.src}: timed out after {timeout_s:g} s"}
        except _Stopped:
            clean(task)
            return dict(CANCELLED)
        if proc.returncode != 0:
            clean(task)
            return {"ok": False, "message": _reason(proc), "exit_status": proc.returncode}
        if task.kind == "convert":
            return {"ok": True, "message": _reason(proc),
                    "detail": json.loads((work / "record.json").read_text(encoding="utf-8"))}
    _put_in_place(made, task.out)
    return {"ok": True, "message": f"{task.src.name}: report in {task.out}", "detail": compare_detail(task.out)}


def _run_child(cmd: list[str], timeout_s: float, stop) -> subprocess.CompletedProcess:
    """``subprocess.run`` that also ends the child when ``stop()`` says the batch was cancelled."""
    deadline = time.monotonic() + timeout_s
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          stdin=subprocess.DEVNULL, env=child_environment()) as proc:
        while True:
            try:
                out, err = proc.communicate(timeout=min(POLL_S, max(deadline - time.monotonic(), 0.01)))
                return subprocess.CompletedProcess(cmd, proc.returncode, out, err)
            except subprocess.TimeoutExpired:
                over = time.monotonic() >= deadline
                if over or stop():
                    _end(proc)
                    raise subprocess.TimeoutExpired(cmd, timeout_s) if over else _Stopped


def _end(proc: subprocess.Popen) -> None:
    """End a job as a farm does: SIGTERM, then after ``END_GRACE_S`` SIGKILL."""
    proc.terminate()
    try:
        proc.communicate(timeout=END_GRACE_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()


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
    compare's staging folders (and a replaced report's). Never a finished output."""
    clean_all([task])


def clean_all(tasks: list[Task]) -> None:
    """``clean`` for many tasks, their output folder listed once (not once a task: a library of
    ten thousand inputs would list a folder of ten thousand files ten thousand times). A hidden
    name is a task's when it begins with one of the prefixes ``clean`` looks for; an empty probe
    folder of ``refusal.writable_folder`` that a killed task left is removed too."""
    prefixes: dict[str, Task] = {}
    for t in tasks:
        prefixes[f".{t.out.name}."] = t  # temporaries_of and the replaced report (.NAME.old-...)
        prefixes[STAGING.format(stem=t.stem)] = t
    folders = {t.out.parent for t in tasks}
    for folder in folders:
        try:
            hidden = [e for e in os.scandir(folder) if e.name.startswith(".")]
        except OSError:
            continue
        for e in hidden:
            if e.name.startswith(refusal.PROBE_PREFIX):  # a killed task's probe: removed if empty
                with contextlib.suppress(OSError):
                    os.rmdir(e.path)
                continue
            cuts = [i + 1 for i, c in enumerate(e.name) if c in ".-"]
            if any(e.name[:i] in prefixes for i in cuts):
                if e.is_dir(follow_symlinks=False):
                    shutil.rmtree(e.path, ignore_errors=True)
                else:
                    with contextlib.suppress(OSError):
                        os.unlink(e.path)
    for t in tasks:
        if t.extra is not None and t.extra.is_dir():
            for tmp in t.extra.glob(".*"):
                with contextlib.suppress(OSError):
                    tmp.unlink()
