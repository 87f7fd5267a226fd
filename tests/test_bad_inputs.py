"""Every subcommand's bad inputs: one line ``perturbed-brdf COMMAND: ...``, exit 2, within 10 s,
no traceback, and nothing written (not even an empty folder). bpy-free: the CLI runs in a
process of its own, and every one of these is refused before Blender would start.

The power check: the same command lines with the input made good pass every check (``--dry-run``)
or run, so each refusal is the input's, not the command line's.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import NEWEST, ROOT
from perturbed_brdf.core import imageio

pytestmark = pytest.mark.skipif(not NEWEST, reason="refused before Blender starts: version-independent, the newest "
                                                   "Blender only")

GLB = ROOT / "tests" / "data" / "gltf" / "NormalTangentTest.glb"
OUT = "OUT"  # stands for the output folder, which must not exist after a refusal

#: (name, argv, words the one line holds); GOOD.png/.glb are real inputs, FAKE.* text files
#: named as images and scenes, DIR.* folders named as files.
CASES = [
    ("bake missing", ["bake", "missing.png", "-o", f"{OUT}/x.exr"], "missing.png: not found"),
    ("bake text as png", ["bake", "FAKE.png", "-o", f"{OUT}/x.exr"], "cannot be read as an image"),
    ("bake empty folder", ["bake", "DIR.png", "-o", f"{OUT}/x.exr"], "folder holds no images"),
    ("bake negative strength", ["bake", "GOOD.png", "-o", f"{OUT}/x.exr", "--strength", "-4"], "positive number"),
    ("bake nan strength", ["bake", "GOOD.png", "-o", f"{OUT}/x.exr", "--strength", "nan"], "positive number"),
    ("bake proc output", ["bake", "GOOD.png", "-o", "/proc/x_offset.exr"], "/proc/x_offset.exr: cannot be written"),
    ("bake misspelt option", ["bake", "GOOD.png", "-o", f"{OUT}/x.exr", "--strenght", "8"],
     "unrecognized arguments: --strenght 8"),
    ("convert missing", ["convert", "missing.glb", "-o", f"{OUT}/x.blend"], "missing.glb: not found"),
    ("convert folder", ["convert", "DIR.glb", "-o", f"{OUT}/x.blend"], "is a folder"),
    ("convert text as glb", ["convert", "FAKE.glb", "-o", f"{OUT}/x.blend"], "not a binary glTF"),
    ("convert text as blend", ["convert", "FAKE.blend", "-o", f"{OUT}/x.blend"], "not a .blend"),
    ("convert text as gltf", ["convert", "FAKE.gltf", "-o", f"{OUT}/x.blend"], "not a glTF"),
    ("convert proc output", ["convert", "GOOD.glb", "-o", "/proc/x.blend"], "/proc/x.blend: cannot be written"),
    ("convert unknown method", ["convert", "GOOD.glb", "-o", f"{OUT}/x.blend", "--method", "bogus"], "invalid choice"),
    ("compare height missing", ["compare", "--quick", "--height", "missing.png", "--out", OUT], "not found"),
    ("compare height text", ["compare", "--quick", "--height", "FAKE.png", "--out", OUT], "cannot be read as an image"),
    ("compare height folder", ["compare", "--quick", "--height", "DIR.png", "--out", OUT], "is a folder"),
    ("compare negative strength", ["compare", "--quick", "--height", "GOOD.png", "--strength", "-4", "--out", OUT],
     "positive number"),
    ("compare nan strength", ["compare", "--quick", "--height", "GOOD.png", "--strength", "nan", "--out", OUT],
     "positive number"),
    ("compare scene missing", ["compare", "--quick", "--scene-file", "missing.blend", "--out", OUT], "not found"),
    ("compare scene text", ["compare", "--quick", "--scene-file", "FAKE.blend", "--out", OUT], "not a .blend"),
    ("compare scene folder", ["compare", "--quick", "--scene-file", "DIR.glb", "--out", OUT], "is a folder"),
    ("compare proc output", ["compare", "--quick", "--out", "/proc/x"], "/proc/x: cannot be written"),
    ("compare unknown method", ["compare", "--quick", "--methods", "bogus", "--out", OUT], "invalid choice"),
    ("batch missing folder", ["batch", "bake", "textures/", "--out", OUT], "textures: not found"),
    ("batch empty folder", ["batch", "bake", "DIR.png", "--out", OUT], "holds no bake inputs"),
    ("batch negative strength", ["batch", "bake", "GOOD.png", "--out", OUT, "--job-args", "--strength -4"],
     "positive number"),
    ("batch nan strength", ["batch", "bake", "GOOD.png", "--out", OUT, "--job-args", "--strength nan"],
     "positive number"),
    ("batch unknown method", ["batch", "convert", "GOOD.glb", "--out", OUT, "--job-args", "--method bogus"],
     "invalid choice"),
    ("batch proc output", ["batch", "convert", "GOOD.glb", "--out", "/proc/x"], "/proc/x: cannot be written"),
    ("verify-osl proc output", ["verify-osl", "--quick", "--out", "/proc/x"], "/proc/x: cannot be written"),
    ("verify-nodes unknown method", ["verify-nodes", "--quick", "--methods", "bogus", "--out", OUT], "invalid choice"),
    ("bench-osl zero size", ["bench-osl", "--quick", "--size", "0", "--out", OUT], "at least 1"),
    ("bench-osl file as output", ["bench-osl", "--quick", "--out", "GOOD.png"], "exists and is not a folder"),
    ("sine-report proc output", ["sine-report", "--out", "/proc/x"], "/proc/x: cannot be written"),
    ("build-extension proc output", ["build-extension", "--out", "/proc/x"], "/proc/x: cannot be written"),
    ("report proc output", ["report", "--out", "/proc/x"], "/proc/x: cannot be written"),
]


def _inputs(tmp: Path) -> None:
    y, x = np.mgrid[0:16, 0:16] / 16
    imageio.write_image(tmp / "GOOD.png", (0.5 + 0.3 * np.sin(6 * x) * np.cos(5 * y)).astype(np.float32), "png16")
    shutil.copy(GLB, tmp / "GOOD.glb")
    for name in ("FAKE.png", "FAKE.glb", "FAKE.blend", "FAKE.gltf"):
        (tmp / name).write_text("not what the name says\n")
    for name in ("DIR.png", "DIR.glb"):
        (tmp / name).mkdir()


def _cli(argv: list[str], cwd: Path, **kw):
    return subprocess.Popen([sys.executable, "-m", "perturbed_brdf.cli", *argv], cwd=cwd, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


def _tree(tmp: Path) -> list[str]:
    return sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*"))


@pytest.mark.parametrize("name,argv,words", CASES, ids=[c[0] for c in CASES])
def test_a_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, name, argv, words):
    _inputs(tmp_path)
    before = _tree(tmp_path)
    t0 = time.monotonic()
    p = _cli(argv, tmp_path)
    out, err = p.communicate(timeout=60)
    seconds = time.monotonic() - t0
    command = argv[0]
    lines = err.strip().splitlines()
    assert p.returncode == 2, (p.returncode, err[-2000:])
    assert len(lines) == 1 and lines[0].startswith(f"perturbed-brdf {command}: ") and words in lines[0], err
    assert "Traceback" not in err + out
    assert seconds < 10, seconds
    assert _tree(tmp_path) == before  # no output, no empty folder, no probe left


#: The power check's good forms: the same commands with the input made good pass every check
#: (compare and batch with --dry-run: checked, nothing rendered; bake runs, it takes a second).
GOOD = [
    ["bake", "GOOD.png", "-o", f"{OUT}.exr"],
    ["compare", "--quick", "--height", "GOOD.png", "--out", OUT, "--dry-run"],
    ["compare", "--quick", "--scene-file", "GOOD.glb", "--out", OUT, "--dry-run"],
    ["batch", "bake", "GOOD.png", "--out", OUT, "--job-args", "--strength 4", "--dry-run"],
    ["batch", "convert", "GOOD.glb", "--out", OUT, "--job-args", "--method exact", "--dry-run"],
]


@pytest.mark.parametrize("argv", GOOD, ids=[" ".join(g[:2]) + (" dry-run" if "--dry-run" in g else "") for g in GOOD])
def test_the_refused_command_lines_pass_their_checks_with_good_inputs(tmp_path, argv):
    _inputs(tmp_path)
    p = _cli(argv, tmp_path)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err[-2000:]
    if "--dry-run" in argv:
        assert "--dry-run: nothing" in out and not (tmp_path / OUT).exists(), out
    else:
        assert (tmp_path / f"{OUT}.exr").is_file()


def test_a_batch_compares_job_args_are_checked_without_writing_where_the_batch_runs(tmp_path):
    """The compare's options are checked once for the batch, and its own --out check (a probe
    folder) is the compare run's, not the batch's: a batch started where nothing can be written
    (here /proc) is not refused for it."""
    _inputs(tmp_path)
    p = _cli(["batch", "compare", str(tmp_path / "GOOD.glb"), "--out", str(tmp_path / OUT), "--job-args",
              "--quick --no-timing", "--dry-run"], Path("/proc"))
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0 and "--dry-run: nothing" in out, err
