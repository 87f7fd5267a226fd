"""Shared test setup: fixed hypothesis profile (no deadline: CI machines are slow and shared)."""
from importlib.metadata import version
from pathlib import Path

from hypothesis import HealthCheck, settings

settings.register_profile("project", deadline=None, max_examples=200,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("project")

ROOT = Path(__file__).resolve().parents[1]
# Third-party maps (MIT, see tests/data/ntp/README.md), vendored so that a clone anywhere tests.
NTP_DATA = ROOT / "tests" / "data" / "ntp"
# The pip bpy module this environment tests (./run test-blender picks it); read from the
# package metadata, since importing bpy here would load the wrong OpenImageIO first.
BPY_VERSION_STR = version("bpy")
BPY_VERSION = tuple(int(x) for x in BPY_VERSION_STR.split(".")[:2])
# Slow checks that do not depend on the Blender version run on the newest listed one only
# (the first line of blender-versions.txt, the default environment's).
NEWEST = BPY_VERSION_STR == next(line.strip() for line in (ROOT / "blender-versions.txt").read_text().splitlines()
                                 if line.strip() and not line.startswith("#"))


def run_bpy(*parts: str, timeout: float = 600, before: str = "") -> str:
    """Run ``code`` in a fresh Python process with the pip bpy module; return its stdout.

    bpy keeps one scene per process, and its bundled OpenImageIO must load before the PyPI
    wheel that other tests import, so every bpy test runs in its own process. The code runs
    after ``import bpy`` and ``perturbed_brdf.blender.runtime.setup()``, with ``tests/`` on the
    path (``inside_blender`` holds the code tests run there); each part is dedented on its
    own, then they are joined. ``before`` runs first, before ``import bpy``. bpy is imported by
    ``bpy_import.one_thread``: the suite's two workers keep both cores busy, and a one-thread
    render would otherwise keep a third thread spinning.
    """
    import subprocess
    import sys
    import textwrap
    prelude = (f"import sys\nsys.path.insert(0, {str(ROOT / 'tests')!r})  # tests/inside_blender\n"
               "from perturbed_brdf.blender import bpy_import\nbpy = bpy_import.one_thread()\n"
               "from perturbed_brdf.blender import runtime\nruntime.setup()\n")
    code = "\n".join(textwrap.dedent(part) for part in parts)
    p = subprocess.run([sys.executable, "-c", textwrap.dedent(before) + "\n" + prelude + code],
                       capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    assert p.returncode == 0, f"bpy process failed ({p.returncode}):\n{p.stdout[-3000:]}\n{p.stderr[-5000:]}"
    return p.stdout


def call_in_blender(function: str, *args, timeout: float = 600):
    """Call ``tests/inside_blender/<module>.<function>(*args)`` in a fresh bpy process (see
    ``run_bpy``) and return its JSON-able result. The arguments must be Python literals."""
    import json
    module, name = function.rsplit(".", 1)
    out = run_bpy(f"""
        import json
        from inside_blender import {module} as _m
        print("CALL-RESULT " + json.dumps(_m.{name}(*{args!r})))
    """, timeout=timeout)
    line = next(x for x in reversed(out.splitlines()) if x.startswith("CALL-RESULT "))
    return json.loads(line[len("CALL-RESULT "):])


# --- What runs where, and in parallel -------------------------------------------------------
# The suite runs on every supported Blender, but a test whose code never starts a bpy process
# (the numpy core, the reports' arithmetic) cannot differ between them: on the older versions it
# is deselected (``suite_plan.touches_bpy`` reads each test's code, and the fixtures and module
# functions it uses, for a bpy process). On the newest every test runs, and a test classified as
# never starting one fails if it does (``_no_python_processes``): the classification is checked
# on every run. Tests marked ``alone`` (they measure the machine's load) run while no other test
# does, under pytest-xdist too (``suite_plan.Turnstile``).
import os as _os
import tempfile as _tempfile
import time as _time

import pytest as _pytest

import suite_plan as _plan


def pytest_configure(config):
    config.addinivalue_line("markers", "alone: measures the machine's load; runs while no other test does")
    if not hasattr(config, "workerinput"):  # the controller (or a plain run): the workers inherit these
        from perturbed_brdf.harness import cache
        made = config._pb_made = []  # removed when the run ends (they were left in /tmp, two a run)
        if not _os.environ.get(cache.ENV):  # one fresh truth cache per suite run, shared by its workers
            _os.environ[cache.ENV] = _tempfile.mkdtemp(prefix="pb_test_cache_")
            made.append(_os.environ[cache.ENV])
        if not _os.environ.get(_plan.LOCK_ENV):
            _os.environ[_plan.LOCK_ENV] = _tempfile.mkdtemp(prefix="pb_test_lock_")
            made.append(_os.environ[_plan.LOCK_ENV])


def pytest_unconfigure(config):
    import shutil
    for folder in getattr(config, "_pb_made", ()):
        shutil.rmtree(folder, ignore_errors=True)


def pytest_collection_modifyitems(config, items):
    _plan.order(items)
    if NEWEST:
        return
    keep = [i for i in items if _plan.touches_bpy(i)]
    gone = [i for i in items if not _plan.touches_bpy(i)]
    if gone:
        config.hook.pytest_deselected(items=gone)
        items[:] = keep
        config._pb_version_independent = len(gone)


def pytest_terminal_summary(terminalreporter, config):
    n = getattr(config, "_pb_version_independent", 0)
    if n:
        terminalreporter.write_line(f"{n} version-independent tests (no bpy process) run on the newest Blender only")


@_pytest.fixture(autouse=True)
def _no_python_processes(request, monkeypatch):
    """A test classified as never starting a bpy process fails if it starts a Python process."""
    if not _plan.touches_bpy(request.node):
        monkeypatch.setattr("subprocess.Popen", _plan.refusing_popen(request.node.nodeid))
    yield


#: A file each test's line is appended to, when set: the suite's timeline (worker, the wall clock
#: at its turn, past the turnstile and at its end, its CPU seconds with its waited-for children's,
#: node id).
TIMELINE_ENV = "PB_TEST_TIMELINE"


#: The turnstile an ``alone`` test keeps for the next test, alone too (at most one).
_HELD: list = []


def _alone(item) -> bool:
    return item.get_closest_marker("alone") is not None


@_pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """The turnstile around a test's whole protocol: the module fixtures its setup makes (a
    comparison, a built scene) are work beside an ``alone`` test too. Consecutive ``alone``
    tests keep it: each let the other workers start a test it then waited for (19 s once)."""
    t0 = _time.time()
    if _HELD:  # held over from the alone test before: the machine is ours, once quiet again
        gate = _HELD.pop()
        _plan.wait_until_quiet()
    else:
        gate = _plan.Turnstile(alone=_alone(item)).__enter__()
    try:
        t1, cpu = _time.time(), _cpu_s()
        yield
    finally:
        if gate.alone and gate.files and nextitem is not None and _alone(nextitem):
            _HELD.append(gate)  # the next test is alone too: no drain of the other workers between
        else:
            gate.__exit__(None, None, None)
    if _os.environ.get(TIMELINE_ENV):  # where a run's wall time went, worker by worker
        worker = _os.environ.get("PYTEST_XDIST_WORKER", "main")
        with open(_os.environ[TIMELINE_ENV], "a") as f:
            f.write(f"{worker} {t0:.2f} {t1:.2f} {_time.time():.2f} {_cpu_s() - cpu:.2f} {item.nodeid}\n")


def _cpu_s() -> float:
    """CPU seconds of this process and of its children waited for (a test's Blender processes)."""
    import resource
    return sum(r.ru_utime + r.ru_stime for r in (resource.getrusage(resource.RUSAGE_SELF),
                                                  resource.getrusage(resource.RUSAGE_CHILDREN)))
