"""Importing the pip bpy module in a process that renders on one thread, so that no idle worker
thread spins beside the render. bpy-free: call ``one_thread()`` before anything imports bpy.

Measured (the disk scene, 320x240, 128 samples, ``threads=1``): under 5.0.1 and 4.5.17 a second
thread sat in ``sched_yield`` for the whole render, 7.4 s of CPU for 3.7 s of wall; 4.2.23 has
no such thread (``tests/test_bpy_import.py`` checks it on the newest). It is a worker of
Blender's task scheduler (oneTBB), which sizes its pool from the process's CPU affinity when bpy
is imported: imported while the process is pinned to one core, with the affinity restored right
after, the pool has no idle worker (3.7 s of CPU for 3.7 s), and a render of two threads still
runs on both cores (Cycles asks the scheduler for its threads). ``compare --no-timing`` (one
thread a render, two workers at once), the two imports alternated twice with the truth cached:
80 and 71 s against 91 and 65 s, within this machine's noise; CPU 127 and 125 s against 147 and
115 s, the system time 6-8 s against 21-24 s. Under Valgrind the spinning worker's instructions
were counted too: four counts of bench-osl's SVM exact/map row spread 5.5e-4 (1.1e-3 in one
suite run, past its 1e-3 bound) imported plainly, and 1e-5 imported by ``one_thread``. The
cost: Blender's own parallel work outside Cycles (a scene's build, image operations) then runs
on one core, so the processes that time renders of several threads (``compare``'s timed phase)
import bpy as usual.
"""
from __future__ import annotations

import os
import sys


def _current_cpu(cpus: set[int]) -> int:
    """The core this process runs on now (Linux's /proc/self/stat, field 39), else the first: two
    processes started together are then pinned apart, as the scheduler had placed them (pinned
    to one core, two counted imports under Valgrind took 8 s longer each)."""
    try:
        with open("/proc/self/stat") as f:
            stat = f.read()
        cpu = int(stat[stat.rindex(")") + 2:].split()[36])
    except (OSError, ValueError, IndexError):
        return min(cpus)
    return cpu if cpu in cpus else min(cpus)


def one_thread():
    """Import bpy with one core in the process's affinity, restore the affinity, and return bpy
    (where bpy is already imported, or the platform has no affinity, plainly)."""
    if "bpy" not in sys.modules and hasattr(os, "sched_setaffinity"):
        cpus = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {_current_cpu(cpus)})
        try:
            import bpy  # noqa: F401
        finally:
            os.sched_setaffinity(0, cpus)
    import bpy
    return bpy
