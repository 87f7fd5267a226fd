"""A library of many small maps: the batch at a studio's scale, against the serial bake and
(optionally) an earlier commit's code on the same library. The figures of docs/batch.md.

    .venv/bin/python scripts/bench_batch_scale.py --out out/bench_batch_scale [--maps 10000] [--size 64]
        [--rounds 2] [--baseline COMMIT]

Each round, interleaved, for this tree's code (and the baseline's: a git worktree of COMMIT, its
package put first on the path):
- ``batch bake LIB --workers 2`` into a fresh folder (the first run), then again (a run that has
  nothing to do), then once more after one map's content changed (that map alone is redone:
  checked by the outputs' modification times);
- ``bake LIB -o DIR --jobs 1`` (the serial command, one process), whose maps every batch map
  equals byte for byte (checked for this tree's code, every map).
The client's own time (from the command's start to the first task sent; recording results)
comes from the batch's report.json, and the scheduler's cost of a task from a no-op benchmark of
the same LocalCluster. Writes bench_batch_scale.json and .md into --out.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _library(folder: Path, n: int, size: int) -> list[Path]:
    from perturbed_brdf.core import imageio
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for i in range(n):
        imageio.write_image(folder / f"h{i:05d}.png", rng.random((size, size, 1)).astype(np.float32), "png16")
    return sorted(folder.iterdir())


def _run(cmd: list[str], env: dict) -> float:
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd[:6])}...: exit {p.returncode}\n{p.stderr[-2000:]}")
    return time.perf_counter() - t0


def _env(package: Path | None) -> dict:
    env = dict(os.environ)
    if package is not None:
        env["PYTHONPATH"] = str(package) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _mtimes(folder: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in folder.glob("*_offset.exr")}


def _batch_round(lib: Path, dest: Path, env: dict, changed: Path, serial: Path | None) -> dict:
    cmd = [sys.executable, "-m", "perturbed_brdf.cli", "batch", "bake", str(lib), "--out", str(dest), "--workers", "2",
           "--quiet"]
    first = _run(cmd, env)
    report = json.loads((dest / "report.json").read_text())
    same = None
    if serial is not None:  # every map, byte for byte, before one is changed
        maps = sorted(serial.glob("*_offset.exr"))
        same = len(maps) == len(report["rows"]) and all(p.read_bytes() == (dest / p.name).read_bytes() for p in maps)
    second = _run(cmd, env)
    before = _mtimes(dest)
    original = changed.read_bytes()
    from perturbed_brdf.core import imageio
    imageio.write_image(changed, np.random.default_rng(12345).random((8, 8, 1)).astype(np.float32), "png16")
    touched = _run(cmd, env)
    changed.write_bytes(original)
    after = _mtimes(dest)
    redone = sorted(n for n in before if after[n] != before[n])
    return {"first_s": first, "second_s": second, "one_changed_s": touched, "redone": redone,
            "client": report.get("client"), "byte_identical_to_serial": same}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--maps", type=int, default=10000)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--baseline", metavar="COMMIT", help="also time this commit's code on the same library")
    a = ap.parse_args()
    out = Path(a.out)
    shutil.rmtree(out, ignore_errors=True)
    folder = out / "library"
    lib = _library(folder, a.maps, a.size)
    codes = {"this tree": None}
    work = Path(tempfile.mkdtemp(prefix="bench_scale_"))
    if a.baseline:
        tree = work / "baseline"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(tree), a.baseline], cwd=ROOT, check=True)
        codes[f"baseline {a.baseline}"] = tree / "addon"
    res: dict = {"maps": a.maps, "size": a.size, "rounds": a.rounds, "runs": {c: [] for c in codes}, "serial_s": []}
    serial = out / "runs" / "serial"
    serial.mkdir(parents=True)
    try:
        res["serial_s"].append(_run([sys.executable, "-m", "perturbed_brdf.cli", "bake", str(folder), "-o", str(serial),
                                     "--jobs", "1", "--quiet"], _env(None)))
        for r in range(a.rounds):
            for name, package in codes.items():
                dest = out / "runs" / f"{r}-{'base' if package else 'tree'}"
                res["runs"][name].append(_batch_round(folder, dest, _env(package), lib[len(lib) // 2],
                                                      serial if package is None else None))
                shutil.rmtree(dest)
    finally:
        shutil.rmtree(serial, ignore_errors=True)
        if a.baseline:
            subprocess.run(["git", "worktree", "remove", "--force", str(work / "baseline")], cwd=ROOT)
        shutil.rmtree(work, ignore_errors=True)
    from bench_batch import dask_overhead
    res["dask"] = [dask_overhead() for _ in range(3)]
    lines = _table(res)
    (out / "bench_batch_scale.json").write_text(json.dumps(res, indent=1))
    (out / "bench_batch_scale.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


def _spread(v: list[float]) -> str:
    return f"{statistics.median(v):.1f}" + (f" ({min(v):.1f}–{max(v):.1f})" if len(v) > 1 else "")


def _table(res: dict) -> list[str]:
    lines = [f"| code | first run, s | second run (nothing to do), s | one map changed, s | redone | "
             f"client before the first task, s | client recording, s |", "|---|---|---|---|---|---|---|"]
    for name, runs in res["runs"].items():
        cl = [r["client"] or {} for r in runs]
        before = [c["before_first_task_s"] for c in cl if c.get("before_first_task_s") is not None]
        rec = [c["record_s"] for c in cl if c.get("record_s") is not None]
        redone = {len(r["redone"]) for r in runs}
        lines.append(f"| {name} | {_spread([r['first_s'] for r in runs])} | {_spread([r['second_s'] for r in runs])} | "
                     f"{_spread([r['one_changed_s'] for r in runs])} | {'/'.join(map(str, sorted(redone)))} map(s) | "
                     f"{_spread(before) if before else 'n/a'} | {_spread(rec) if rec else 'n/a'} |")
    per_task = statistics.median(o["per_task_ms"] for o in res["dask"])
    lines += ["", f"{res['maps']} maps of {res['size']}², two local workers; medians of {res['rounds']} interleaved "
              f"round(s), (min–max). The serial command (`bake LIB -o DIR --jobs 1`, one process): "
              f"{_spread(res['serial_s'])} s; every map of this tree's batch byte-identical to it, every round: "
              f"{all(r['byte_identical_to_serial'] for r in res['runs']['this tree'])}. "
              f"A no-op Dask task costs {per_task:.2f} ms on this LocalCluster (2000 tasks, median of 3)."]
    return lines


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    sys.exit(main())
