"""``blender.bpy_import.one_thread``: bpy imported so that a one-thread render has no idle worker
spinning beside it, while a two-thread render still gets its second thread. Each process
renders a 64x64 plane at 300 samples on one and on two threads, timed on the wall and the
process's CPU clock. About 6 s (two bpy processes), run alone (it reads how much of the machine
the process used); on the newest Blender only, whose scheduler has the spinning worker
(measured on 4.5.17 too; 4.2.23 has none)."""
import json
import os
import subprocess
import sys

import pytest

from conftest import NEWEST, ROOT

pytestmark = pytest.mark.skipif(not NEWEST or not sys.platform.startswith("linux"),
                                reason="the newest Blender's scheduler, on Linux (CPU affinity)")

_PROCESS = """
import json, os, sys, time
if sys.argv[1] == "one_thread":
    from perturbed_brdf.blender import bpy_import
    bpy = bpy_import.one_thread()
else:
    import bpy
from perturbed_brdf.blender import runtime
runtime.setup()
from perturbed_brdf.jobs import bench_osl

scene, _ = bench_osl.bench_scene(size=64, samples=1, threads=1, osl=False)
bpy.ops.render.render()
out = {"affinity": sorted(os.sched_getaffinity(0)), "cpus": os.cpu_count()}
for threads in (1, 2):
    scene.render.threads, scene.cycles.samples = threads, 300
    w0, c0 = time.perf_counter(), time.process_time()
    bpy.ops.render.render()
    out[threads] = {"wall": time.perf_counter() - w0, "cpu": time.process_time() - c0}
print("RESULT " + json.dumps(out))
"""


def _run(how: str) -> dict:
    p = subprocess.run([sys.executable, "-c", _PROCESS, how], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(next(x for x in p.stdout.splitlines() if x.startswith("RESULT "))[7:])


def ratio(r, threads):
    return r[str(threads)]["cpu"] / r[str(threads)]["wall"]


@pytest.mark.alone
@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="a second core to spin on")
def test_one_thread_leaves_no_spinning_worker_and_two_threads_still_get_two():
    plain, pinned = _run("plain"), _run("one_thread")
    # the quirk: imported plainly, a one-thread render keeps a second core busy (measured: 2.0 x;
    # a quarter of the machine taken by the hypervisor, as seen here, would make it 1.5 x)
    assert ratio(plain, 1) > 1.3, plain
    # imported by one_thread: the render's one thread alone (1.0 x), and the affinity whole again
    assert ratio(pinned, 1) < 1.15, pinned
    assert len(pinned["affinity"]) == len(plain["affinity"]) == pinned["cpus"]
    # a two-thread render still runs on two cores (measured: 1.9 x)
    assert ratio(pinned, 2) > 1.3, pinned
