"""``perturbed-brdf build-extension``: the installable Blender extension zip, validated.

Stages ``addon/perturbed_brdf`` with the shader (``osl/``) copied in, then runs Blender's own
extension tool (``blender_ext.py`` from the bpy package's ``bl_pkg/cli``): ``validate`` on the
staged folder, ``build``, and ``validate`` on the zip.
"""
from __future__ import annotations

import argparse
import importlib.util
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

from . import refusal

PACKAGE = Path(__file__).resolve().parents[1]


def blender_ext() -> Path:
    """Blender's extension command-line tool inside the pip bpy package."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("the bpy package is not installed (pip install bpy==5.0.1)")
    root = Path(list(spec.submodule_search_locations)[0])
    hits = sorted(root.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not hits:
        raise FileNotFoundError(f"blender_ext.py not found under {root}")
    return hits[-1]


def _run(args: list[str]) -> str:
    p = subprocess.run([sys.executable, str(blender_ext()), *args], capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"blender_ext {args[0]} failed:\n{p.stdout}{p.stderr}")
    return p.stdout + p.stderr


def stage(dst: Path) -> Path:
    """Copy the package and the shader into ``dst/perturbed_brdf``."""
    from ..core import osl_source
    pkg = dst / "perturbed_brdf"
    shutil.copytree(PACKAGE, pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "osl"))
    src = osl_source.shader_dir()
    (pkg / "osl").mkdir()
    for f in sorted(src.iterdir()):  # the shader and its headers; not the benchmark's stress shader
        if f.suffix in (".osl", ".h") and f.name != osl_source.STRESS_NAME:
            shutil.copy2(f, pkg / "osl" / f.name)
    return pkg


def build(out: Path) -> tuple[Path, str]:
    """Build and validate; returns the zip and the tool's output."""
    manifest = tomllib.loads((PACKAGE / "blender_manifest.toml").read_text(encoding="utf-8"))
    out.mkdir(parents=True, exist_ok=True)
    zip_path = out / f"{manifest['id']}-{manifest['version']}.zip"
    log = []
    with tempfile.TemporaryDirectory(prefix="pb_ext_") as tmp:
        pkg = stage(Path(tmp))
        log.append(_run(["validate", str(pkg)]))
        tmp_zip = Path(tmp) / zip_path.name
        log.append(_run(["build", "--source-dir", str(pkg), "--output-filepath", str(tmp_zip)]))
        log.append(_run(["validate", str(tmp_zip)]))
        shutil.move(str(tmp_zip), zip_path)  # only a validated zip reaches the output folder
    return zip_path, "".join(log)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="dist", help="output folder for the zip (default: dist)")


def run(args: argparse.Namespace) -> int:
    refusal.writable_folder(args.out)
    try:
        path, log = build(Path(args.out))
    except RuntimeError as e:  # Blender's tool refused the package
        raise refusal.Failed(str(e)) from None
    print(log.strip())
    print(f"build-extension: wrote {path} (validated by Blender's extension tool)")
    return 0
