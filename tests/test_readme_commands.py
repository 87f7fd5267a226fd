"""Every command line in the README's code blocks, run as written in a copy of this clone (its
example inputs made by the test: scene.glb, scene.blend, textures/, scenes/, pipeline.py).

- Lines that render for minutes (``./run report``, ``compare``, ``batch compare``) run with
  ``--dry-run`` added: every option and input checked as the real run checks it, nothing
  rendered (the real runs are test_compare's, test_scene_file's and test_batch's).
- ``blender --command extension ...`` runs the same tool inside the pip module (what the
  application runs), as test_addon's build check does.
- ``./run test`` is this suite: CI runs it (``.ci/run``), so it is checked to be CI's command.

Every other line runs to the end and must exit 0; the headless block's pipeline must have used
the installed extension and wired both of the walkthrough's lamps.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import NEWEST, ROOT, call_in_blender
from perturbed_brdf.core import imageio

pytestmark = pytest.mark.skipif(not NEWEST, reason="the README's commands are the newest Blender's (./run uses it)")

README = (ROOT / "README.md").read_text()
#: A block, its marker (``<!-- name -->`` just above it) and its language.
BLOCK = re.compile(r"(?:<!-- ([\w-]+) -->\s*)?```(\w*)\n(.*?)```", re.S)
#: Lines whose real run takes minutes: checked with --dry-run.
LONG = re.compile(r"^\./run (report|cli compare|cli batch compare)\b")


def _blocks() -> list[tuple[str | None, str, str]]:
    return [(m.group(1), m.group(2), m.group(3)) for m in BLOCK.finditer(README)]


def _shell_blocks() -> list[str]:
    return [body for _, lang, body in _blocks() if lang in ("sh", "")]


def _as_run(line: str) -> str | None:
    """The line as this test runs it (None: not run here, see the module's docstring)."""
    cmd, _, _comment = line.partition(" #")
    cmd = cmd.strip()
    if re.match(r"^\./run test\b", cmd):
        return None
    if LONG.match(cmd):
        return cmd + " --dry-run"
    if cmd.startswith("blender --command extension "):
        from perturbed_brdf.jobs import build_extension
        return f"{sys.executable} {build_extension.blender_ext()} {cmd.split(maxsplit=3)[3]}"
    return cmd


@pytest.fixture(scope="module")
def clone(tmp_path_factory):
    """The clone's files (tracked and new), its environment linked, and the README's example
    inputs."""
    d = tmp_path_factory.mktemp("readme") / "clone"
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.split("\0")
    for f in filter(None, files):
        if (ROOT / f).is_file():
            (d / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / f, d / f)
    (d / ".venv").symlink_to(ROOT / ".venv")
    shutil.copy(ROOT / "tests" / "data" / "gltf" / "NormalTangentTest.glb", d / "scene.glb")
    p = subprocess.run([sys.executable, "examples/scene_file.py", "--out", "scene.blend"], cwd=d,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    (d / "scenes").mkdir()
    shutil.copy(d / "scene.blend", d / "scenes" / "example.blend")
    (d / "textures").mkdir()
    y, x = np.mgrid[0:32, 0:32] / 32
    for i in (1, 2):
        imageio.write_image(d / "textures" / f"h{i}.png", (0.5 + 0.3 * np.sin(6 * i * x) * np.cos(5 * y))
                            .astype(np.float32), "png16")
    named = {m: body for m, _, body in _blocks() if m}
    (d / "pipeline.py").write_text(named["headless-snippet"] + named["headless-steps"])
    return d


def test_every_readme_line_is_run_here_or_is_the_suite_ci_runs():
    lines = [ln for b in _shell_blocks() for ln in b.strip().splitlines() if ln.strip()]
    assert len(lines) >= 15, lines  # the blocks were found
    skipped = [ln for ln in lines if _as_run(ln) is None]
    assert [ln.split("#")[0].strip() for ln in skipped] == ["./run test"], skipped
    assert "./run test-matrix" in (ROOT / ".ci" / "run").read_text()  # CI: ./run test on every Blender


@pytest.mark.parametrize("index", range(len(_shell_blocks())))
def test_the_readmes_commands_run_as_written(clone, index):
    block = _shell_blocks()[index]
    script = "\n".join(filter(None, (_as_run(ln) for ln in block.strip().splitlines() if ln.strip())))
    env = {k: v for k, v in os.environ.items() if k not in ("BLENDER_USER_RESOURCES", "PYTHONPATH")}
    p = subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=clone, capture_output=True, text=True,
                       timeout=600, env=env)
    assert p.returncode == 0, (script, p.stdout[-3000:], p.stderr[-3000:])
    assert "Traceback" not in p.stdout + p.stderr, p.stderr[-3000:]
    for line in script.splitlines():
        if line.endswith("--dry-run"):
            assert "--dry-run: nothing" in p.stdout, p.stdout
    if "pipeline.py" in script:  # the headless block: the installed extension did the three steps
        assert "with the installed extension bl_ext.user_default.perturbed_brdf" in p.stdout, p.stdout[-3000:]
        assert (clone / "out" / "blender-user" / "extensions" / "user_default" / "perturbed_brdf").is_dir()
        lamps = call_in_blender("readme_cases.lamps_of", str(clone / "out" / "walkthrough" / "walkthrough.blend"))
        assert lamps == {"Perturbed BRDF Plane": ["Sun", "Point"]}, lamps
    assert not list(clone.glob("out/*/.batch.lock"))


def test_the_walkthrough_alone_uses_this_clones_add_on(clone, tmp_path):
    p = subprocess.run([sys.executable, "examples/addon_walkthrough.py", "--out", str(tmp_path), "--size", "32"],
                       cwd=clone, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "with this clone's add-on" in p.stdout, p.stdout[-2000:]
    assert call_in_blender("readme_cases.lamps_of", str(tmp_path / "walkthrough.blend")) \
        == {"Perturbed BRDF Plane": ["Sun", "Point"]}
