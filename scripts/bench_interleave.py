"""Two orders of the same bracketed pairs, alternated round by round in one bpy process: the
protocol's, sweep by sweep (R V R W R, each a sweep of 1, 2 and 16 samples), against render by
render (for each sample count: R V R W R), which puts each variant's render beside its
reference's. Prints each order's pooled spread of the pair log ratio (as ``harness.timing``
pools it) on both clocks. A benchmark: it asserts nothing.

    .venv/bin/python scripts/bench_interleave.py --scene disk --rounds 24 [--threads 1]

About two minutes at 24 rounds. Classic against exact/map (V) and isotropic/exact (W), 320x240.
"""
import argparse
import sys
import tempfile
import time
from pathlib import Path

COUNTS = (1, 2, 16)
ORDER = ("R", "V", "R", "W", "R")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="disk")
    ap.add_argument("--rounds", type=int, default=24)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)
    if a.threads == 1:
        from perturbed_brdf.blender import bpy_import
        bpy_import.one_thread()
    from perturbed_brdf.blender import runtime
    import bpy
    runtime.setup()
    from perturbed_brdf.harness import scene_build as sb, scenes, timing
    h = sb.build(scenes.SCENES[a.scene], Path(tempfile.mkdtemp()), resolution=(320, 240), samples=16,
                 threads=a.threads)
    mats = {"R": sb.add_variant(h, "R", "classic", "exact", "exact", 20.0),
            "V": sb.add_variant(h, "V", "exact", "exact", "map", 20.0),
            "W": sb.add_variant(h, "W", "isotropic", "exact", "exact", 20.0)}
    scene = h["scene"]

    def render(key, k):
        sb.use(h, mats[key])
        scene.cycles.samples = k
        w0, c0 = time.perf_counter(), time.process_time()
        bpy.ops.render.render()
        return {"wall": time.perf_counter() - w0, "cpu": time.process_time() - c0}
    for key in mats:  # each material's first use compiles its shader
        render(key, 1)
    rounds = {"sweep by sweep": [], "render by render": []}
    for rnd in range(a.rounds):
        for order in sorted(rounds, reverse=rnd % 2 == 1):  # alternated, each first in turn
            t = [{} for _ in ORDER]
            steps = ([(i, k) for i in range(len(ORDER)) for k in COUNTS] if order == "sweep by sweep"
                     else [(i, k) for k in COUNTS for i in range(len(ORDER))])
            for i, k in steps:
                t[i][k] = render(ORDER[i], k)
            rounds[order].append(t)
    for order, rs in rounds.items():  # the pairs as the protocol's own arithmetic reads them
        ref, var = [], {"V": [], "W": []}
        for t in rs:
            sw = [timing.Sweep(list(COUNTS), [x[k]["wall"] for k in COUNTS], [x[k]["cpu"] for k in COUNTS], 16)
                  for x in t]
            n = len(ref)
            ref += [sw[0], sw[2], sw[4]]
            for key, i, before in (("V", 1, n), ("W", 3, n + 1)):
                sw[i].before, sw[i].after = before, before + 1
                var[key].append(sw[i])
        for clock in ("cpu", "wall"):
            iv = timing.pooled_intervals({k: timing.pair_logs(v, ref, "per_sample", clock) for k, v in var.items()})
            print(f"{a.scene}, {a.threads} thread(s), {order}, {clock}: pooled spread "
                  f"{100 * iv['V']['pooled_sd_log']:.1f} %, ratios V {iv['V']['ratio']:.3f} W {iv['W']['ratio']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
