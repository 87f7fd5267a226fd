"""Batch against serial on this machine: the figures of docs/batch.md.

    .venv/bin/python scripts/bench_batch.py --out out/bench_batch [--rounds 2]

For each kind, the same inputs three ways, interleaved round by round: the serial command once per
input in a shell-like loop (what a user without ``batch`` runs), ``batch --workers 1`` and
``batch --workers 2`` (each batch into a fresh folder, so nothing is skipped):
- bake: 40 height maps of 512 x 512 (bake's own ``--jobs 2`` on the folder, too);
- convert: 10 scene files (the two Khronos models, the example scene as .blend and .glb, copied);
- compare: 4 scene files, ``--quick --no-timing`` (a timed compare holds the machine: it is never
  run two at a time on one machine).
Dask's overhead per task is the ``--workers 1`` batch's wall time less the sum of its tasks' own
seconds, over the tasks. Writes bench_batch.json and bench_batch.md into --out.
"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "perturbed_brdf.cli"]
COMPARE_ARGS = ["--quick", "--no-timing"]


def _run(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if p.returncode not in (0,):
        raise SystemExit(f"{' '.join(cmd[:6])}...: exit {p.returncode}\n{p.stderr[-2000:]}")
    return time.perf_counter() - t0


def _inputs(work: Path) -> dict[str, list[Path]]:
    from perturbed_brdf.core import imageio
    from scipy.ndimage import gaussian_filter
    maps = work / "maps"
    maps.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for i in range(40):
        h = gaussian_filter(rng.random((512, 512)), 3)
        imageio.write_image(maps / f"h{i:02d}.png", ((h - h.min()) / np.ptp(h)).astype(np.float32)[..., None], "png16")
    scenes = work / "scenes"
    scenes.mkdir(exist_ok=True)
    subprocess.run([sys.executable, str(ROOT / "examples" / "scene_file.py"), "--out", str(scenes / "example.blend"),
                    "--glb", str(scenes / "example.glb")], check=True, capture_output=True, cwd=ROOT)
    base = sorted((ROOT / "tests" / "data" / "gltf").glob("*.glb")) + [scenes / "example.blend", scenes / "example.glb"]
    lib = work / "library"
    lib.mkdir(exist_ok=True)
    convert = []
    for i in range(10):
        src = base[i % len(base)]
        convert.append(shutil.copy(src, lib / f"{src.stem}_{i}{src.suffix}"))
    compare = [shutil.copy(scenes / "example.blend", lib / f"cmp_{i}.blend") for i in range(4)]
    return {"bake": sorted(maps.iterdir()), "convert": [Path(p) for p in convert], "compare": [Path(p) for p in compare]}


def _serial(kind: str, files: list[Path], dest: Path) -> float:
    dest.mkdir(parents=True)
    total = 0.0
    for f in files:
        if kind == "bake":
            cmd = CLI + ["bake", str(f), "-o", str(dest / f"{f.stem}_offset.exr"), "--jobs", "1", "--quiet"]
        elif kind == "convert":
            cmd = CLI + ["convert", str(f), "-o", str(dest / f"{f.stem}.blend"), "--maps", str(dest / f"{f.stem}_maps")]
        else:
            cmd = CLI + ["compare", "--scene-file", str(f), "--out", str(dest / f.stem), *COMPARE_ARGS]
        total += _run(cmd)
    return total


def _batch(kind: str, files: list[Path], dest: Path, workers: int) -> tuple[float, float]:
    extra = [f"--job-args={' '.join(COMPARE_ARGS)}"] if kind == "compare" else []
    wall = _run(CLI + ["batch", kind, *map(str, files), "--out", str(dest), "--workers", str(workers), "--quiet", *extra])
    rows = json.loads((dest / "report.json").read_text())["rows"]
    return wall, sum(r["seconds"] for r in rows)


def _noop(i):
    return i


def dask_overhead(tasks: int = 2000) -> dict:
    """A LocalCluster of 2 (as batch starts it): its start, the cost of a no-op task, its close."""
    from distributed import Client
    from perturbed_brdf.jobs import batch_run
    t0 = time.perf_counter()
    cluster = batch_run._local_cluster(2, 2)
    client = Client(cluster)
    t1 = time.perf_counter()
    client.gather(client.map(_noop, range(tasks), pure=False))
    t2 = time.perf_counter()
    client.close()
    cluster.close()
    return {"start_s": t1 - t0, "per_task_ms": 1e3 * (t2 - t1) / tasks, "close_s": time.perf_counter() - t2}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--kinds", nargs="+", default=["bake", "convert", "compare"])
    a = ap.parse_args()
    out = Path(a.out)
    shutil.rmtree(out, ignore_errors=True)
    dask_runs = [dask_overhead() for _ in range(3)]
    inputs = {k: v for k, v in _inputs(out / "inputs").items() if k in a.kinds}
    res: dict = {k: {"serial": [], "workers1": [], "workers2": [], "task_s": [], "n": len(v)} for k, v in inputs.items()}
    res.setdefault("bake", {"n": 0})["bake_jobs2"] = []
    for r in range(a.rounds):
        for kind, files in inputs.items():
            w = out / "runs" / f"{kind}{r}"
            res[kind]["serial"].append(_serial(kind, files, w / "serial"))
            wall, tasks = _batch(kind, files, w / "w1", 1)
            res[kind]["workers1"].append(wall)
            res[kind]["task_s"].append(tasks)
            res[kind]["workers2"].append(_batch(kind, files, w / "w2", 2)[0])
            if kind == "bake":
                (w / "j2").mkdir()
                res[kind]["bake_jobs2"].append(_run(CLI + ["bake", str(files[0].parent), "-o", str(w / "j2"),
                                                          "--jobs", "2", "--quiet"]))
            shutil.rmtree(w)
    lines = ["| kind | inputs | serial commands, s | batch --workers 1, s | batch --workers 2, s | speed-up (serial / 2 workers) "
             "| Dask overhead per task (1 worker), s |", "|---|---|---|---|---|---|---|"]
    for kind, x in res.items():
        if not isinstance(x, dict) or "serial" not in x:
            continue
        med = {k: statistics.median(v) for k, v in x.items() if isinstance(v, list) and v}
        per_task = (med["workers1"] - med["task_s"]) / x["n"]
        lines.append(f"| {kind} | {x['n']} | {med['serial']:.1f} | {med['workers1']:.1f} | {med['workers2']:.1f} | "
                     f"{med['serial'] / med['workers2']:.2f} | {per_task:.2f} |")
    if res["bake"]["bake_jobs2"]:
        lines.append(f"\nbake's own `--jobs 2` on the folder: {statistics.median(res['bake']['bake_jobs2']):.1f} s.")
    lines.append(f"\nMedians of {a.rounds} interleaved rounds; every figure in bench_batch.json. A LocalCluster of 2 "
                 f"starts in {statistics.median(o['start_s'] for o in dask_runs):.2f} s, closes in "
                 f"{statistics.median(o['close_s'] for o in dask_runs):.2f} s, and a no-op task costs "
                 f"{statistics.median(o['per_task_ms'] for o in dask_runs):.2f} ms (2000 tasks; median of 3).")
    res["dask"] = dask_runs
    (out / "bench_batch.json").write_text(json.dumps(res, indent=1))
    (out / "bench_batch.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
