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
    own, then they are joined. ``before`` runs first, before ``import bpy``.
    """
    import subprocess
    import sys
    import textwrap
    prelude = (f"import sys\nsys.path.insert(0, {str(ROOT / 'tests')!r})  # tests/inside_blender\n"
               "import bpy\nfrom perturbed_brdf.blender import runtime\nruntime.setup()\n")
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
