#!/usr/bin/env python3
"""Bake scale and speed: bake time against OpenImageIO's own read + write, and peak memory.

  bench_bake.py --size 4096 --out out/bench_bake        # speed: bake vs OIIO read+write
  bench_bake.py --size 16384 --memory --out out/...      # peak resident memory of a bake

Writes bench_bake.json and bench_bake.md into --out. The height map is generated (16-bit
PNG, procedural), so the numbers can be reproduced anywhere.
"""
from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from perturbed_brdf.core import bake, imageio


def make_height(path: Path, size: int) -> None:
    """A 16-bit procedural height map, written in bands."""
    x = np.arange(size, dtype=np.float32) / size
    with imageio.AtomicWriter(path, size, size, imageio.channel_names(1), "png16", {}) as w:
        for y0 in range(0, size, 512):
            y = (np.arange(y0, min(size, y0 + 512), dtype=np.float32) / size)[:, None]
            h = 0.5 + 0.25 * np.sin(40 * x[None, :] + 13 * y) * np.cos(29 * y - 7 * x[None, :])
            w.write_rows(h[..., None])
        w.commit()


def oiio_only(src: Path, dst: Path, channels: int) -> None:
    """What OpenImageIO alone needs: read every scanline, write a same-sized half EXR."""
    with imageio.Reader(src) as r:
        h, wdt = r.info.height, r.info.width
        with imageio.AtomicWriter(dst, wdt, h, imageio.channel_names(channels), "exr-half", {}) as w:
            for y0 in range(0, h, bake.BAND_ROWS):
                y1 = min(h, y0 + bake.BAND_ROWS)
                band = r.rows(y0, y1)
                w.write_rows(np.repeat(band, channels, axis=-1))
            w.commit()


def child_peak_rss(cmd: list[str]) -> tuple[float, float]:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    return time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=4096)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--memory", action="store_true", help="one bake in a child process, peak RSS")
    ap.add_argument("--out", default="out/bench_bake")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    layout = "cos_sin_tilt"
    res: dict = {"size": args.size, "input": "16-bit PNG, 1 channel", "output": f"half EXR, {layout}"}
    with tempfile.TemporaryDirectory(prefix="pbrdf-bench-", dir=out) as tmp:
        src = Path(tmp) / "height.png"
        t0 = time.perf_counter()
        make_height(src, args.size)
        res["generate_s"] = time.perf_counter() - t0
        if args.memory:
            cmd = [sys.executable, "-m", "perturbed_brdf.cli", "bake", str(src), "-o",
                   str(Path(tmp) / "o.exr"), "--format", "exr-half", "--strength", "8", "--quiet"]
            secs, peak = child_peak_rss(cmd)
            res.update({"bake_s": secs, "peak_rss_mib": peak})
        else:
            bake_t, oiio_t = [], []
            for _ in range(args.repeats):  # interleaved
                t0 = time.perf_counter()
                oiio_only(src, Path(tmp) / "base.exr", len(bake.LAYOUTS[layout]))
                oiio_t.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                bake.bake_file(src, Path(tmp) / "o.exr",
                               bake.BakeOptions(strength=8, layout=layout, format="exr-half"))
                bake_t.append(time.perf_counter() - t0)
            res.update({"repeats": args.repeats, "oiio_read_write_s": oiio_t, "bake_s": bake_t,
                        "oiio_median_s": statistics.median(oiio_t),
                        "bake_median_s": statistics.median(bake_t)})
            res["ratio_bake_to_oiio"] = res["bake_median_s"] / res["oiio_median_s"]
    tag = f"{args.size}{'_memory' if args.memory else ''}"
    (out / f"bench_bake_{tag}.json").write_text(json.dumps(res, indent=2))
    lines = [f"# Bake benchmark, {args.size}x{args.size}", ""] + [f"- {k}: {v}" for k, v in res.items()]
    (out / f"bench_bake_{tag}.md").write_text("\n".join(lines) + "\n")
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
