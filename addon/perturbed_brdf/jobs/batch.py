"""``perturbed-brdf batch``: bake, convert or compare a whole library on Dask (one machine or many).

Each input is one task on a Dask cluster: by default a LocalCluster of single-threaded worker
processes, one per core (``--workers N``); ``--scheduler tcp://HOST:8786`` uses a running cluster
instead. Outputs are named by each input's stem in the one folder ``--out`` (bake:
DIR/<stem>_offset.exr; convert: DIR/<stem>.blend, its maps in DIR/<stem>_maps/; compare:
DIR/<stem>/). DIR/batch.json records every input's content hash and result: a second run skips
what is done and unchanged and redoes what changed or failed. A bad input is one line in the
summary and the exit status, and the rest finish; Ctrl-C leaves no half-written output.
DIR/report.html (+ report.md, report.json) covers the library.
"""
from __future__ import annotations

import argparse
import contextlib
import shlex
from pathlib import Path

from . import batch_keys, batch_plan, batch_record, refusal
from .batch_plan import KINDS, PlanError
from .refusal import Refused

EPILOG = """examples:
  perturbed-brdf batch bake maps/ --out baked/ --job-args "--strength 8 --layout cos"
  perturbed-brdf batch convert library/*.glb scenes.txt --out converted/ --workers 4
  perturbed-brdf batch compare scenes/ --out reports/ --job-args "--quick --no-timing"
  perturbed-brdf batch convert library/ --out converted/ --scheduler tcp://farm-head:8786
A cluster of your own: on one machine
  dask scheduler
then on every machine (each with this project's environment and the same paths to the inputs and
--out, e.g. a shared file system)
  dask worker tcp://farm-head:8786 --nworkers 1 --nthreads 1 --death-timeout 60
A compare that times (no --no-timing) needs a machine to itself: it runs one task at a time on
each machine, and refuses a cluster with two workers on one machine."""

#: Options the batch sets for each task, which --job-args may not.
_OWN = {"bake": ("-o", "--output", "--normal-out", "--jobs", "--force"),
        "convert": ("-o", "--output", "--maps", "--json", "--force"),
        "compare": ("--out", "--scene-file", "--scene", "--height", "--normal", "--dry-run")}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("kind", choices=KINDS, help="the job each input gets: bake (height or normal maps), "
                                               "convert or compare (scene files: .blend, .glb, .gltf)")
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="files, folders (their files of the kind), globs (a double star recurses), or manifests "
                        "(.txt: a path a line; .json: a list of paths; relative to the manifest)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="the output folder (created if missing; default out/batch-KIND, e.g. out/batch-bake)")
    p.add_argument("--job-args", default="", metavar="ARGS",
                   help="options for every task's job, as one string, e.g. \"--strength 8\" for bake "
                        "(see that command's --help; the batch sets the input and output)")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes, one task each at a time (default: one per core; 1 for "
                        "a timed compare)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="a running Dask scheduler (tcp://HOST:8786) instead of a local cluster")
    p.add_argument("--timeout", type=float, default=3600.0, metavar="S",
                   help="seconds a task may take before it is stopped and counted as failed (default 3600)")
    p.add_argument("--retries", type=int, default=2,
                   help="times a task is rerun when its worker died under it (default 2)")
    p.add_argument("--quiet", action="store_true", help="no progress bar, only the summary")
    p.add_argument("--dry-run", action="store_true",
                   help="check the options and the inputs, say how many tasks there are, and stop (nothing written)")


class _ArgError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, not argparse's usage and exit
        raise _ArgError(message)


def job_args(kind: str, text: str) -> tuple[list[str], argparse.Namespace]:
    """--job-args as the job's own parser reads them and checked as the job checks them, once
    (a strength the bake refuses refuses the batch, not each task); ``PlanError`` names an
    option that is unknown, malformed, out of range or the batch's own."""
    from .batch_tasks import job_parser
    try:
        words = shlex.split(text)
    except ValueError as e:
        raise PlanError(f"--job-args: {e}") from None
    own = [w for w in words if w.split("=")[0] in _OWN[kind]]
    if own:
        raise PlanError(f"--job-args: {own[0]} is set by the batch for each input (see --out and --dry-run)")
    p = _Parser(prog=kind, allow_abbrev=False, add_help=False)
    for action in job_parser(kind)._actions:
        p._add_action(action)
    fixed = {"bake": ["IN", "-o", "OUT"], "convert": ["IN", "-o", "OUT.blend"], "compare": ["--out", "OUT"]}[kind]
    try:
        ns = p.parse_args(fixed + words)
        _check_values(kind, ns)
    except (_ArgError, Refused) as e:
        raise PlanError(f"--job-args: {e}") from None
    return words, ns


def _check_values(kind: str, ns: argparse.Namespace) -> None:
    """The job's own checks of its options, without its inputs (the batch has many)."""
    if kind == "bake":
        from ..core.imageio import ImageError
        from .bake import options
        try:
            options(ns).validate()
        except ImageError as e:
            raise Refused(str(e)) from None
    elif kind == "compare":
        from . import compare
        ns.scene_file = "each input.blend"  # what the batch sets; the file itself is each task's
        compare.settings(ns, scene_checked=False)
        ns.scene_file = None


def _versions(kind: str) -> dict:
    from importlib.metadata import PackageNotFoundError, version
    import perturbed_brdf
    out = {"perturbed_brdf": perturbed_brdf.__version__}
    names = ("numpy", "OpenImageIO") if kind == "bake" else ("bpy",)
    for name in names:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


LOCK_NAME = ".batch.lock"


def _lock(out: Path):
    """One batch at a time in a folder: a second one would clean up the first one's work."""
    import fcntl
    fh = open(out / LOCK_NAME, "w")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        raise PlanError(f"{out}: another batch is running in this folder") from None
    return fh


@contextlib.contextmanager
def _locked(out: Path):
    """The folder's lock for the batch's run, and no lock file after it, however it ends (the
    file goes while this batch still holds it: another batch that opened it meanwhile was
    refused)."""
    lock = _lock(out)
    try:
        yield lock
    finally:
        with contextlib.suppress(OSError):
            (out / LOCK_NAME).unlink()
        lock.close()


def _plan(args: argparse.Namespace, out: Path):
    """Everything checked before the output folder is made: (words, tasks, timed)."""
    words, ns = job_args(args.kind, args.job_args)
    timed = args.kind == "compare" and not ns.no_timing
    if args.workers is not None and args.workers < 1:
        raise PlanError("--workers must be at least 1")
    if timed and (args.workers or 1) > 1:
        raise PlanError(f"--workers {args.workers}: a timed compare needs the machine to itself; give "
                        f"--workers 1, or --job-args \"--no-timing\" to compare errors only, in parallel")
    if not (args.timeout > 0 and args.retries >= 0):
        raise PlanError("--timeout must be positive and --retries at least 0")
    inputs = batch_plan.collect(args.kind, args.inputs)
    tasks = batch_plan.tasks(args.kind, inputs, out.resolve(), getattr(ns, "format", None))
    refusal.writable_folder(out)
    return words, tasks, timed


def run(args: argparse.Namespace) -> int:
    """Plan, skip what is done, run the rest on Dask, record, report; 0 when every input
    succeeded, 1 when one failed, 2 when the batch was refused (nothing written), 130 when
    interrupted, 143 when cancelled."""
    import time
    from .batch_run import Runner
    started = time.perf_counter()
    out = Path(args.out or f"out/batch-{args.kind}")
    try:
        words, tasks, timed = _plan(args, out)
    except PlanError as e:
        raise Refused(str(e)) from None
    if args.dry_run:
        print(f"batch: would {args.kind} {len(tasks)} input(s) into {out}" + (f" with {shlex.join(words)}" if words else "")
              + "; --dry-run: nothing done or written")
        return 0
    with refusal.new_folder(out):
        out.mkdir(parents=True, exist_ok=True)
        try:
            with _locked(out):
                state = batch_record.State(out)
                settings = batch_keys.settings_key(args.kind, words, _versions(args.kind))
                runner = Runner(args, tasks, words, state, settings, timed)
                runner.started = started
                return runner.run()
        except PlanError as e:
            raise Refused(str(e)) from None
