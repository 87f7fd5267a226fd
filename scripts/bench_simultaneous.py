"""Two timing orders compared: the protocol's back-to-back bracketed pairs (R V R on one core)
against the reference and the variant rendered at the same time, one on each core, swapping
cores every pair (whatever slows the machine then slows both).

    .venv/bin/python scripts/bench_simultaneous.py --out out/simultaneous --runs 3 --pairs 10

Two bpy worker processes build the disk scene (320x240, one render thread each) with classic and
exact/map; each pair's ratio is the variant's render time over the reference's (back to back:
over the mean of the reference renders around it). Writes ``simultaneous.json`` and
``simultaneous.md``: per render length and run, the spread (standard deviation of the log ratio,
in %) of each order, and their ratio. A benchmark: it asserts nothing.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

WORKER = r"""
import os, sys, time, json
from pathlib import Path
from perturbed_brdf.blender import runtime
import bpy
runtime.setup()
from perturbed_brdf.harness import scene_build as sb, scenes
h = sb.build(scenes.SCENES["disk"], Path(sys.argv[1]), resolution=(320, 240), samples=16, threads=1)
mats = {"R": sb.add_variant(h, "R", "classic", "exact", "exact", 20.0),
        "V": sb.add_variant(h, "V", "exact", "exact", "map", 20.0)}
print("READY", flush=True)
for line in sys.stdin:
    cmd = line.split()
    if cmd[0] == "pin":
        os.sched_setaffinity(0, {int(cmd[1])})
        print("OK", flush=True)
    elif cmd[0] == "render":
        sb.use(h, mats[cmd[1]])
        h["scene"].cycles.samples = int(cmd[2])
        t0 = time.perf_counter()
        bpy.ops.render.render()
        print(f"T {time.perf_counter() - t0:.6f}", flush=True)
    elif cmd[0] == "quit":
        break
"""


class Worker:
    def __init__(self, work: Path):
        self.p = subprocess.Popen([sys.executable, "-c", WORKER, str(work)], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        self._wait("READY")

    def _wait(self, word: str) -> str:
        for line in self.p.stdout:
            if line.startswith(word):
                return line
        raise RuntimeError("worker ended")

    def send(self, line: str) -> None:
        self.p.stdin.write(line + "\n")
        self.p.stdin.flush()

    def pin(self, core: int) -> None:
        self.send(f"pin {core}")
        self._wait("OK")

    def result(self) -> float:
        return float(self._wait("T ").split()[1])

    def render(self, mat: str, samples: int) -> float:
        self.send(f"render {mat} {samples}")
        return self.result()

    def close(self) -> None:
        self.send("quit")
        self.p.wait(timeout=60)


def back_to_back(w: Worker, samples: int, pairs: int) -> list[float]:
    """R V R V R ... on one core: each V over the mean of the R renders around it."""
    w.pin(0)
    logs, r = [], w.render("R", samples)
    for _ in range(pairs):
        v = w.render("V", samples)
        r2 = w.render("R", samples)
        logs.append(math.log(v / ((r + r2) / 2)))
        r = r2
    return logs


def simultaneous(a: Worker, b: Worker, samples: int, pairs: int) -> list[float]:
    """R on one core and V on the other at the same time, the cores swapped every pair."""
    logs = []
    for i in range(pairs):
        (wr, wv) = (a, b) if i % 2 == 0 else (b, a)
        wr.pin(0)
        wv.pin(1)
        wr.send(f"render R {samples}")
        wv.send(f"render V {samples}")
        r, v = wr.result(), wv.result()
        logs.append(math.log(v / r))
    return logs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--pairs", type=int, default=10)
    ap.add_argument("--samples", type=int, nargs="+", default=[16, 48, 64])
    a = ap.parse_args(argv)
    if (os.cpu_count() or 1) < 2:
        print("bench_simultaneous: needs two cores", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        w1, w2 = Worker(Path(tmp) / "a"), Worker(Path(tmp) / "b")
        try:
            for w in (w1, w2):  # warm: the first renders compile and load
                w.render("R", 4), w.render("V", 4)
            for run in range(a.runs):
                for s in a.samples:  # interleaved: each run takes both orders at each length
                    t0 = time.perf_counter()
                    bb = back_to_back(w1, s, a.pairs)
                    si = simultaneous(w1, w2, s, a.pairs)
                    rows.append({"run": run + 1, "samples": s, "pairs": a.pairs,
                                 "back_to_back": {"spread_pct": 100 * statistics.stdev(bb),
                                                  "ratio": math.exp(statistics.mean(bb))},
                                 "simultaneous": {"spread_pct": 100 * statistics.stdev(si),
                                                  "ratio": math.exp(statistics.mean(si))},
                                 "seconds": round(time.perf_counter() - t0, 1)})
                    print(json.dumps(rows[-1]), flush=True)
        finally:
            w1.close()
            w2.close()
    (out / "simultaneous.json").write_text(json.dumps({"rows": rows, "cpu": _cpu()}, indent=1))
    lines = ["| run | samples | back to back: spread % (ratio) | simultaneous: spread % (ratio) |",
             "|---|---|---|---|"]
    for r in rows:
        b, s = r["back_to_back"], r["simultaneous"]
        lines.append(f"| {r['run']} | {r['samples']} | {b['spread_pct']:.1f} ({b['ratio']:.3f}) | "
                     f"{s['spread_pct']:.1f} ({s['ratio']:.3f}) |")
    for order in ("back_to_back", "simultaneous"):
        med = statistics.median(r[order]["spread_pct"] for r in rows)
        lines.append(f"\nMedian spread, {order.replace('_', ' ')}: {med:.1f} %")
    (out / "simultaneous.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


def _cpu() -> str:
    try:
        return next(x.split(":", 1)[1].strip() for x in Path("/proc/cpuinfo").read_text().splitlines()
                    if x.startswith("model name"))
    except (OSError, StopIteration):
        return "?"


if __name__ == "__main__":
    sys.exit(main())
