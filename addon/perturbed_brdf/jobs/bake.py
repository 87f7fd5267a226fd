"""``perturbed-brdf bake``: one file, several files or a folder, in parallel worker processes.

Each failure is one line naming the file and the problem; the others go on; a summary closes
the run; the exit code is 0 only when every input baked. Before any work the run's outputs are
planned: an output that would replace an input of the run, another output, or a file this tool
did not write refuses the whole run (exit 2); inputs that are our own maps are skipped. Files
are baked in worker processes, so a native-library crash on one file is that file's failure.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Callable

from ..core.bake import (CONVENTIONS, DEFAULT_LAYOUT, DEFAULT_STRENGTH, EDGES, FILTERS, LAYOUTS,
                         NORMAL_ENCODINGS, BakeOptions, bake_file, is_offset_layout)
from ..core.imageio import FORMATS, ImageError, Reader, format_for, native_stderr_silenced
from ..core.io_atomic import temporaries_of
from . import refusal
from .refusal import IMAGE_SUFFIXES, Refused

IMAGE_EXTENSIONS = set(IMAGE_SUFFIXES)
PROGRESS_MIN_PIXELS = 4 * 1024 * 1024

EPILOG = """examples:
  perturbed-brdf bake height.png -o height_offset.exr --strength 10
  perturbed-brdf bake normal_dx.png -o offset.png --from normal --convention directx --format png16
  perturbed-brdf bake normal_xneg.png -o offset.exr --from normal --flip-x
  perturbed-brdf bake maps/ -o baked/ --jobs 2          (every image in maps/, one output each)
  perturbed-brdf bake a.png b.tif -o baked/ --layout cos --normal-out baked/
layouts: """ + ", ".join(f"{k} ({' '.join(v)})" for k, v in LAYOUTS.items())


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="height or normal map file(s), or a folder")
    p.add_argument("-o", "--output", required=True,
                   help="required: the output file (one input) or an existing folder (several inputs or a folder)")
    p.add_argument("--from", dest="source", choices=("height", "normal"), default="height",
                   help="what the input holds: height (grey heights, the default) or normal (a tangent-space "
                        "normal map); a normal map given as a height map is warned about")
    p.add_argument("--strength", type=float, default=DEFAULT_STRENGTH,
                   help=f"height rise, in texel widths, of a full-range step (height 0 to 1); default {DEFAULT_STRENGTH:g}")
    p.add_argument("--filter", choices=FILTERS, default="central", help="slope filter (default central)")
    p.add_argument("--edges", choices=EDGES, default="wrap", help="wrap (tileable, default) or clamp")
    p.add_argument("--channel", type=int, default=None,
                   help="height channel index (default: mean of the colour channels; alpha never)")
    p.add_argument("--convention", choices=CONVENTIONS, default="opengl",
                   help="green direction of an input normal map (default opengl)")
    p.add_argument("--flip-x", action="store_true",
                   help="the input normal map has x (red) negated, as some tools write it")
    p.add_argument("--flip-y", action="store_true",
                   help="the input normal map has y (green) negated: the same as --convention directx")
    p.add_argument("--normal-encoding", choices=NORMAL_ENCODINGS, default="rgb",
                   help="rgb: z = 2b - 1; zzero: z = b; xy: z derived (default rgb)")
    p.add_argument("--layout", choices=tuple(LAYOUTS), default=DEFAULT_LAYOUT,
                   help=f"what the map stores (default {DEFAULT_LAYOUT}: offset and tilt, three channels)")
    p.add_argument("--format", choices=tuple(FORMATS), default=None,
                   help="output storage (default: from the extension; .exr -> float EXR)")
    p.add_argument("--normal-out", default=None,
                   help="also write the tangent-space normal map (OpenGL) to this file or folder")
    p.add_argument("--force", action="store_true",
                   help="replace earlier outputs of this tool (never an input, nor any other file)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes for several inputs")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def _collect(inputs: list[str]) -> list[Path]:
    files: list[Path] = []
    for s in inputs:
        p = Path(s)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.is_file() and q.suffix.lower() in IMAGE_EXTENSIONS
                           and not q.name.startswith("."))  # hidden: our own temporaries among them
            if not found:
                raise ImageError(f"{p}: folder holds no images ({', '.join(sorted(IMAGE_EXTENSIONS))})")
            files += found
        else:  # named: refused when it is missing or not an image, before any work
            files.append(refusal.image_file(p))
    return files


def _ours(path: Path) -> dict | None:
    """The metadata of a map this tool baked (offset or normal), or None for any other file."""
    try:
        with native_stderr_silenced(), Reader(path) as r:
            meta = r.info.meta
    except ImageError:
        return None
    return meta if meta.get("perturbed_brdf") is not None else None


def _skip_reason(path: Path, source: str) -> str | None:
    """Why an input is not baked: it is one of our offset maps (or, baked as a height, one of
    our normal maps); None to bake it."""
    meta = _ours(path) if path.is_file() else None
    if meta is None:
        return None
    made_from = f" (baked from {meta['source_file']})" if meta.get("source_file") else ""
    if is_offset_layout(meta.get("layout")):
        return f"{path}: already a perturbed_brdf offset map{made_from}; skipped"
    if source == "height":
        return f"{path}: a normal map baked by perturbed_brdf{made_from}; skipped (bake it with --from normal)"
    return None


def _targets(files: list[Path], output: Path, normal_out: str | None, fmt: str | None,
             many: bool) -> list[tuple[Path, Path, Path | None]]:
    ext = FORMATS[fmt][0] if fmt else ".exr"
    if many and not output.is_dir():
        raise ImageError(f"{output}: with several inputs, -o must be an existing folder")
    nout = Path(normal_out) if normal_out else None
    out = []
    for f in files:
        dst = output / f"{f.stem}_offset{ext}" if output.is_dir() else output
        if nout is None:
            n = None
        elif nout.is_dir():
            n = nout / f"{f.stem}_normal.exr"
        elif many:
            raise ImageError(f"{nout}: with several inputs, --normal-out must be an existing folder")
        else:
            n = nout
        out.append((f, dst, n))
    return out


def _check_plan(plan: list[tuple[Path, Path, Path | None]], force: bool) -> None:
    """Refuse a run in which any output would replace an input of the run, another output,
    or a file that is not an earlier output of ours (those only with ``force``)."""
    def key(p: Path) -> str:
        return os.path.realpath(p)
    inputs = {key(src): src for src, _, _ in plan}
    written: dict[str, Path] = {}
    for src, *outs in plan:
        for out in (o for o in outs if o is not None):
            k = key(out)
            if k == key(src):
                raise ImageError(f"{out}: output path is the input file; refusing to overwrite it")
            if k in inputs:
                raise ImageError(f"{out}: this output of {src.name} would replace the input {inputs[k]}; "
                                 f"refusing the run (choose another -o or --normal-out)")
            if k in written:
                raise ImageError(f"{out}: both {written[k].name} and {src.name} would write it; "
                                 f"refusing the run")
            written[k] = src
            if out.is_file():
                if _ours(out) is None:
                    raise ImageError(f"{out}: exists and is not a map baked by perturbed_brdf; "
                                     f"refusing to replace it (choose another output)")
                if not force:
                    raise ImageError(f"{out}: exists (an earlier bake); use --force to replace it")


class _Contained:
    """Bakes in worker processes, so that a crash in a native library (a malformed or unusual
    file) is that file's one-line failure and the other files go on.

    Each worker takes one file at a time over a pipe; one that dies is replaced. Workers are
    spawned (not forked: OpenImageIO keeps threads), and only they open images for baking.
    Progress comes back over the pipe, so only this process writes to the terminal.
    """

    def __init__(self, jobs: int, show: bool, serve: Callable | None = None):
        import multiprocessing as mp
        self.ctx, self.jobs, self.show = mp.get_context("spawn"), max(1, jobs), show
        self.serve = serve or _serve  # the worker loop (a module-level function: it is spawned)
        self.progress_open = False

    def _spawn(self):
        parent, child = self.ctx.Pipe()
        proc = self.ctx.Process(target=self.serve, args=(child,), daemon=True)
        proc.start()
        child.close()
        return parent, proc

    def end_progress_line(self) -> None:
        if self.progress_open:
            print(file=sys.stderr, flush=True)
            self.progress_open = False

    def run(self, tasks: list[tuple], report: Callable[[int, tuple], None]) -> list[tuple]:
        from multiprocessing.connection import wait
        results: list[tuple | None] = [None] * len(tasks)
        todo = list(range(len(tasks)))
        idle: list = []
        busy: dict = {}  # connection -> (process, task index)
        try:
            while todo or busy:
                while todo and len(busy) < self.jobs:
                    conn, proc = idle.pop() if idle else self._spawn()
                    i = todo.pop(0)
                    conn.send(tasks[i])
                    busy[conn] = (proc, i)
                for conn in wait(list(busy)):
                    proc, i = busy[conn]
                    try:
                        kind, value = conn.recv()
                    except (EOFError, OSError):  # the worker died with this file
                        proc.join()
                        del busy[conn]
                        conn.close()
                        results[i] = (False, f"{tasks[i][0]}: {_death(proc.exitcode)}", None)
                        _remove_temporaries(tasks[i][1], tasks[i][2])
                        self.end_progress_line()
                        report(i, results[i])
                        continue
                    if kind == "progress":
                        if self.show:
                            print(f"\rbake: {Path(tasks[i][0]).name} {100 * value:5.1f}%", end="",
                                  file=sys.stderr, flush=True)
                            self.progress_open = True
                        continue
                    del busy[conn]
                    idle.append((conn, proc))
                    results[i] = value
                    self.end_progress_line()
                    report(i, value)
        finally:
            self.end_progress_line()
            for conn, proc in idle + [(c, p) for c, (p, _) in busy.items()]:
                with contextlib.suppress(OSError):
                    conn.send(None)
                conn.close()
            for proc, _ in busy.values():  # interrupted: each aborts its bake and removes its temporaries
                proc.terminate()
            for conn, proc in idle + [(c, p) for c, (p, _) in busy.items()]:
                proc.join(timeout=10)
                if proc.is_alive():
                    proc.kill()
        return results


def _remove_temporaries(*targets: str | None) -> None:
    """What a dead worker left: the temporary files beside its outputs."""
    for t in filter(None, targets):
        for tmp in temporaries_of(Path(t)):
            with contextlib.suppress(OSError):
                tmp.unlink()


def _death(exitcode: int | None) -> str:
    import signal
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"the image library crashed on this file ({name}); it may be corrupt or an unusual variant"
    return f"the bake process ended unexpectedly (exit status {exitcode})"


def _serve(conn) -> None:
    """Worker loop: bake each task sent, answer ("progress", f)... then ("done", result).

    The image libraries print their own messages (libpng, OpenEXR) straight to the process's
    stderr; the worker's stderr goes nowhere, since each failure's one line (with the library's
    own text, from OpenImageIO's ``geterror``) comes back in the result."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and ends the workers:
    signal.signal(signal.SIGTERM, _interrupted)  # with SIGTERM, which aborts the bake (no temp file left)
    os.dup2(os.open(os.devnull, os.O_WRONLY), 2)  # for good: see native_stderr_silenced
    while True:
        try:
            task = conn.recv()
        except EOFError:
            return
        if task is None:
            return
        try:
            res = _work(*task, lambda f: conn.send(("progress", f)))
        except Exception as e:  # noqa: BLE001 - a bug must still be one line, not a dead worker
            res = (False, f"{task[0]}: internal error ({type(e).__name__}: {e})", None)
        conn.send(("done", res))


def _interrupted(signum, frame):
    raise KeyboardInterrupt


def _work(src: str, dst: str, nout: str | None, opts: dict, show: bool, progress: Callable[[float], None]):
    """One bake: returns (ok, message, result dict)."""
    try:
        big = False
        if show:
            with Reader(src) as r:
                big = r.info.width * r.info.height >= PROGRESS_MIN_PIXELS
        t0 = time.perf_counter()
        res = bake_file(src, dst, BakeOptions(**opts), nout, progress if big else None)
        return True, f"{src} -> {dst} ({res.width}x{res.height}, {time.perf_counter() - t0:.2f} s)", asdict(res)
    except ImageError as e:
        return False, str(e), None
    except MemoryError:
        return False, f"{src}: out of memory", None
    except OSError as e:
        return False, f"{src}: {e.strerror or e}", None


def options(args: argparse.Namespace) -> BakeOptions:
    """The bake's options from its command line (``batch`` takes the same)."""
    return BakeOptions(source=args.source, strength=args.strength, filter=args.filter,
                       edges=args.edges, convention=args.convention, flip_x=args.flip_x,
                       flip_y=args.flip_y, normal_encoding=args.normal_encoding, channel=args.channel,
                       layout=args.layout, format=args.format)


def run(args: argparse.Namespace) -> int:
    opts = options(args)
    try:
        opts.validate()
        files = _collect(args.inputs)
        many = len(files) > 1 or any(Path(s).is_dir() for s in args.inputs)
        skipped = {f: why for f in files if (why := _skip_reason(f, args.source))}
        plan = _targets([f for f in files if f not in skipped], Path(args.output), args.normal_out,
                        args.format, many)
        _check_plan(plan, args.force)
        for _, dst, _ in plan:  # the storage its name and --format give, now rather than after the bake
            format_for(dst, args.format)
        one_a_folder = {o.parent: o for _, *outs in plan for o in outs if o is not None}
        for out in one_a_folder.values():  # a probe a folder, not a file: a folder of 10 000 maps
            if not out.parent.is_dir():
                raise Refused(f"{out}: output folder {out.parent} does not exist")
            refusal.writable_file(out)
    except ImageError as e:
        raise Refused(str(e)) from None
    for why in skipped.values():
        print(f"bake: {why}", file=sys.stderr)
    if not plan:
        print("bake: nothing to bake", file=sys.stderr)
        return 0
    od = asdict(opts)
    show = not args.quiet
    tasks = [(str(s), str(d), str(n) if n else None, od, show and len(plan) == 1) for s, d, n in plan]
    done = [0]

    def report(i, res):
        done[0] += 1
        if show and len(plan) > 1:  # a failure's reason comes once, in the error lines below
            print(f"bake: [{done[0]}/{len(plan)}] " + (f"ok: {res[1]}" if res[0] else f"FAILED: {tasks[i][0]}"),
                  file=sys.stderr)
    results = _Contained(min(args.jobs, len(plan)), show).run(tasks, report)
    failed = [m for ok, m, _ in results if not ok]
    for ok, msg, res in results:
        if ok:
            if len(plan) == 1:
                print(f"bake: {msg}")
            for w in res["warnings"]:
                print(f"bake: warning: {w}", file=sys.stderr)
        else:
            print(f"bake: error: {msg}", file=sys.stderr)
    if len(plan) > 1 or skipped:
        print(f"bake: {len(plan) - len(failed)} of {len(plan)} baked, {len(failed)} failed"
              + (f", {len(skipped)} skipped" if skipped else ""))
    return 0 if not failed else 1
