"""``perturbed-brdf bake``: one file, several files or a folder, in parallel worker processes.

Each failure is one line naming the file and the problem; the others go on; a summary closes
the run; the exit code is 0 only when every input baked.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict
from pathlib import Path

from ..core.bake import (CONVENTIONS, EDGES, FILTERS, LAYOUTS, NORMAL_ENCODINGS, BakeOptions,
                         bake_file)
from ..core.imageio import FORMATS, ImageError

IMAGE_EXTENSIONS = {".png", ".exr", ".tif", ".tiff", ".jpg", ".jpeg", ".tga", ".bmp", ".hdr"}
PROGRESS_MIN_PIXELS = 4 * 1024 * 1024

EPILOG = """examples:
  perturbed-brdf bake height.png -o height_offset.exr --strength 10
  perturbed-brdf bake normal_dx.png -o offset.png --from normal --convention directx --format png16
  perturbed-brdf bake maps/ -o baked/ --jobs 2          (every image in maps/, one output each)
  perturbed-brdf bake a.png b.tif -o baked/ --layout cos --normal-out baked/
layouts: """ + ", ".join(f"{k} ({' '.join(v)})" for k, v in LAYOUTS.items())


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="height or normal map file(s), or a folder")
    p.add_argument("-o", "--output", required=True,
                   help="output file (one input) or an existing folder (several inputs or a folder)")
    p.add_argument("--from", dest="source", choices=("height", "normal"), default="height")
    p.add_argument("--strength", type=float, default=1.0,
                   help="height rise, in texel widths, of a full-range step (height 0 to 1); default 1")
    p.add_argument("--filter", choices=FILTERS, default="central", help="slope filter (default central)")
    p.add_argument("--edges", choices=EDGES, default="wrap", help="wrap (tileable, default) or clamp")
    p.add_argument("--channel", type=int, default=None,
                   help="height channel index (default: mean of the colour channels; alpha never)")
    p.add_argument("--convention", choices=CONVENTIONS, default="opengl",
                   help="green direction of an input normal map (default opengl)")
    p.add_argument("--normal-encoding", choices=NORMAL_ENCODINGS, default="rgb",
                   help="rgb: z = 2b - 1; zzero: z = b; xy: z derived (default rgb)")
    p.add_argument("--layout", choices=tuple(LAYOUTS), default="cos_sin_tilt")
    p.add_argument("--format", choices=tuple(FORMATS), default=None,
                   help="output storage (default: from the extension; .exr -> float EXR)")
    p.add_argument("--normal-out", default=None,
                   help="also write the tangent-space normal map (OpenGL) to this file or folder")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes for several inputs")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def _collect(inputs: list[str]) -> list[Path]:
    files: list[Path] = []
    for s in inputs:
        p = Path(s)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.is_file() and q.suffix.lower() in IMAGE_EXTENSIONS)
            if not found:
                raise ImageError(f"{p}: folder holds no images ({', '.join(sorted(IMAGE_EXTENSIONS))})")
            files += found
        else:
            files.append(p)
    return files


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
    dsts = [d for _, d, _ in out]
    if len(set(dsts)) != len(dsts):
        raise ImageError(f"{output}: two inputs would write the same output (same file stem)")
    return out


def _work(src: str, dst: str, nout: str | None, opts: dict, show: bool):
    """Worker: returns (ok, message, result dict)."""
    def progress(frac: float) -> None:
        print(f"\rbake: {Path(src).name} {100 * frac:5.1f}%", end="", file=sys.stderr, flush=True)
    try:
        from ..core.imageio import Reader
        big = False
        if show:
            with Reader(src) as r:
                big = r.info.width * r.info.height >= PROGRESS_MIN_PIXELS
        t0 = time.perf_counter()
        res = bake_file(src, dst, BakeOptions(**opts), nout, progress if big else None)
        if big:
            print(file=sys.stderr)
        return True, f"{src} -> {dst} ({res.width}x{res.height}, {time.perf_counter() - t0:.2f} s)", asdict(res)
    except ImageError as e:
        return False, str(e), None
    except MemoryError:
        return False, f"{src}: out of memory", None
    except OSError as e:
        return False, f"{src}: {e.strerror or e}", None


def run(args: argparse.Namespace) -> int:
    opts = BakeOptions(source=args.source, strength=args.strength, filter=args.filter,
                       edges=args.edges, convention=args.convention,
                       normal_encoding=args.normal_encoding, channel=args.channel,
                       layout=args.layout, format=args.format)
    try:
        opts.validate()
        files = _collect(args.inputs)
        many = len(files) > 1 or any(Path(s).is_dir() for s in args.inputs)
        jobs = _targets(files, Path(args.output), args.normal_out, args.format, many)
    except ImageError as e:
        print(f"bake: error: {e}", file=sys.stderr)
        return 2
    od = asdict(opts)
    results = []
    show = not args.quiet
    if len(jobs) == 1 or args.jobs <= 1:
        results = [_work(str(s), str(d), str(n) if n else None, od, show) for s, d, n in jobs]
    else:
        with ProcessPoolExecutor(max_workers=min(args.jobs, len(jobs))) as pool:
            futs = [pool.submit(_work, str(s), str(d), str(n) if n else None, od, False) for s, d, n in jobs]
            for f in as_completed(futs):
                results.append(f.result())
                ok, msg, _ = results[-1]
                if show:
                    print(f"bake: [{len(results)}/{len(jobs)}] {'ok' if ok else 'FAILED'}: {msg}", file=sys.stderr)
    failed = [m for ok, m, _ in results if not ok]
    for ok, msg, res in results:
        if ok:
            if len(jobs) == 1:
                print(f"bake: {msg}")
            for w in res["warnings"]:
                print(f"bake: warning: {w}", file=sys.stderr)
        else:
            print(f"bake: error: {msg}", file=sys.stderr)
    if len(jobs) > 1:
        print(f"bake: {len(jobs) - len(failed)} of {len(jobs)} baked, {len(failed)} failed")
    return 0 if not failed else 1
