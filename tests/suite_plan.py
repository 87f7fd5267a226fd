"""What the suite runs where (conftest uses it): which tests start a bpy process, and the
turnstile that lets a load-measuring test run alone beside pytest-xdist's other workers."""
from __future__ import annotations

import ast
import fcntl
import functools
import os
import subprocess
import sys
import time
from pathlib import Path

#: Names whose use means a bpy process: the helpers that start one, and any subprocess (the CLI's
#: jobs and the worker commands all run under the bpy module). Generous by design: a test wrongly
#: counted here only runs on every version.
BPY_NAMES = frozenset({"run_bpy", "call_in_blender", "subprocess", "Popen", "executable", "artist_run",
                       "COUNT_COMMAND", "compare_worker", "run_worker", "instructions"})
#: The slowest modules, slowest first (their spans in a fresh clone's run, 2026-12-24, 3 workers
#: on 2 cores, 89-186 s): each module goes to one worker in this order (``run`` turns off
#: pytest-xdist's own reordering by test count), so the long ones start first and the short ones
#: fill in at the end.
SLOWEST_FIRST = ("test_batch.py", "test_scene_file.py", "test_convert.py", "test_scene_file_eevee.py",
                 "test_instructions.py", "test_compare.py", "test_eevee.py", "test_artist_scene.py",
                 "test_batch_cluster.py", "test_nodes.py", "test_compare_svm.py", "test_addon.py",
                 "test_bake_inputs.py", "test_eevee_shadows.py", "test_cycles_shadows.py", "test_osl.py",
                 "test_timing.py", "test_readme_commands.py", "test_truth_cache.py", "test_sharp_edges.py",
                 "test_bad_inputs.py", "test_auto_choice.py", "test_sine_report.py", "test_bake.py")
#: The folder of the turnstile's lock files (set by conftest for the whole run, workers included).
LOCK_ENV = "PB_TEST_LOCK_DIR"


@functools.lru_cache(maxsize=None)
def _module_uses(path: str) -> dict[str, set[str]]:
    """Each module-level function's and class's names used (Name ids and attribute names)."""
    tree = ast.parse(Path(path).read_text())
    uses = {}
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            uses[node.name] = {n.id for n in ast.walk(node) if isinstance(n, ast.Name)} | \
                              {n.attr for n in ast.walk(node) if isinstance(n, ast.Attribute)}
    return uses


@functools.lru_cache(maxsize=None)
def _reaches_bpy(path: str, name: str) -> bool:
    uses, seen, todo = _module_uses(path), set(), [name]
    while todo:
        n = todo.pop()
        if n in seen or n not in uses:
            continue
        seen.add(n)
        if uses[n] & BPY_NAMES:
            return True
        todo.extend(uses[n])
    return False


def touches_bpy(item) -> bool:
    """Whether a test item, a fixture of its module it uses, or a module-level function or class
    either reaches, may start a bpy process. A test module's ``pytestmark`` naming the newest
    Blender only is run there anyway."""
    path = str(item.path)
    names = [item.originalname if hasattr(item, "originalname") else item.name, *item.fixturenames]
    return any(_reaches_bpy(path, n) for n in names)


def order(items) -> None:
    """``SLOWEST_FIRST`` first, each module's tests kept together and in their order."""
    rank = {name: i for i, name in enumerate(SLOWEST_FIRST)}
    items.sort(key=lambda i: rank.get(i.path.name, len(rank)))


def refusing_popen(nodeid: str):
    """A ``subprocess.Popen`` that refuses Python processes (any other program runs)."""
    real = subprocess.Popen

    class Refusing(real):
        def __init__(self, args, *a, **kw):
            argv = [args] if isinstance(args, (str, bytes, os.PathLike)) else list(args)
            prog = os.path.basename(str(argv[0])) if argv else ""
            if str(argv[0]) == sys.executable or prog.startswith("python"):
                raise AssertionError(f"{nodeid} is classified as starting no bpy process (tests/suite_plan.py) "
                                     f"but starts {prog}: use a name of BPY_NAMES so that it runs on every Blender")
            super().__init__(args, *a, **kw)
    return Refusing


#: An ``alone`` test starts once the machine is this quiet (the busy share of its CPUs, the
#: hypervisor's steal not counted), or after ``QUIET_WAIT_S`` whatever the load.
QUIET_SHARE, QUIET_WAIT_S = 0.2, 30.0


def _busy_share(seconds: float = 0.5) -> float:
    """The share of the machine's CPU time spent busy over ``seconds`` (``/proc/stat``)."""
    def read():
        with open("/proc/stat") as f:
            user, nice, system, idle, iowait, irq, softirq, steal = (int(x) for x in f.readline().split()[1:9])
        return user + nice + system + irq + softirq, idle + iowait
    b0, i0 = read()
    time.sleep(seconds)
    b1, i1 = read()
    return (b1 - b0) / max(1, (b1 - b0) + (i1 - i0))


def wait_until_quiet(share: float = QUIET_SHARE, wait_s: float = QUIET_WAIT_S) -> float:
    """Wait while the machine is busier than ``share`` (a process the previous test started
    may still be ending: a cancelled batch's workers and their Blenders), at most ``wait_s``;
    returns the last share measured."""
    t0 = time.monotonic()
    while (last := _busy_share()) > share and time.monotonic() - t0 < wait_s:
        pass
    return last


class Turnstile:
    """Reader-writer lock over files: every test holds ``data`` shared, an ``alone`` test holds
    it exclusive; both pass the ``turn`` lock first, so a waiting ``alone`` test is not starved
    by a stream of shared ones. An ``alone`` test then waits for the machine to be quiet
    (``wait_until_quiet``). Without ``LOCK_ENV`` (a bare run) it does nothing."""

    def __init__(self, alone: bool):
        self.alone, self.files = alone, []

    def __enter__(self):
        d = os.environ.get(LOCK_ENV)
        if not d:
            return self
        turn, data = (open(Path(d) / n, "a") for n in ("turn", "data"))
        self.files = [turn, data]
        fcntl.flock(turn, fcntl.LOCK_EX)
        fcntl.flock(data, fcntl.LOCK_EX if self.alone else fcntl.LOCK_SH)
        if not self.alone:
            fcntl.flock(turn, fcntl.LOCK_UN)
        else:
            wait_until_quiet()
        return self

    def __exit__(self, *exc):
        for f in reversed(self.files):
            fcntl.flock(f, fcntl.LOCK_UN)
            f.close()
