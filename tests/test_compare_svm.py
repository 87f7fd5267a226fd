"""``compare --engine svm``: the rows in Cycles SVM, the shader program of every GPU, run on the
CPU (issue 42): node materials with Cycles' own shadows, the truth still OSL.

- the built-in scenes (``--quick``): every row's errors recomputed from its saved images, the
  sphere's classic and exact rows shadowed by Cycles (its bumps shadow each other), the report
  naming the path;
- the example scene file (``--quick --tune``): native equals the file's own Cycles SVM render
  made by the test's own helper (``inside_blender/scene_file_cases.svm_render``), and the
  tuned file holds node twins with Cycles' shadowed surface.

Newest Blender only: the engine's plumbing is version-independent, and the shadowed surface
itself is checked on every Blender by ``test_cycles_shadows.py``."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from conftest import NEWEST, ROOT, call_in_blender, run_bpy
from perturbed_brdf.core import imageio
from perturbed_brdf.harness.scenes import Variant

pytestmark = pytest.mark.skipif(not NEWEST, reason="the engine's plumbing is version-independent: the newest "
                                                   "Blender only (test_cycles_shadows runs on every one)")
SIZE, SAMPLES = (128, 96), 4


def _compare(*args, timeout=900):
    p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "compare", "--engine", "svm", *args],
                       capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    return p


def _read(path):
    return imageio.read_image(path)[0][..., :3].astype(np.float64)


def _rel(a, b):
    """p99 of |a - b| relative to b, floored at 5 % of b's median (a dark backdrop)."""
    return float(np.percentile(np.abs(a - b) / np.maximum(b, 0.05 * np.median(b)), 99))


@pytest.fixture(scope="module")
def builtin(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare_svm")
    # errors only: the timing phase is the engine's plumbing as test_compare checks it
    _compare("--quick", "--no-timing", "--methods", "exact", "isotropic", "--sines", "exact", "--out", str(out))
    return out, json.loads((out / "results.json").read_text())


def test_the_rows_render_in_svm_and_their_figures_come_from_their_images(builtin):
    out, r = builtin
    st = r["settings"]
    assert st["engine"] == "svm" and st["shading_system"].startswith("SVM") and st["device"] == "CPU"
    assert "Cycles SVM" in (out / "report.md").read_text()
    for s in r["scenes"]:
        x = s["exponents"][0]
        ref = _read(out / "renders" / s["name"] / f"{Variant(x['exponent'], 'classic').stem}.exr")
        for v in x["variants"]:
            assert v["status"] == "ok", v
            d = _read(out / "renders" / s["name"] / f"{Variant(x['exponent'], v['name']).stem}.exr") - ref
            rmse = math.sqrt(float(np.mean(d * d)))
            assert abs(rmse - v["rmse"]) <= 1e-9 * max(1, rmse) and abs(np.abs(d).max() - v["max_abs"]) < 1e-9
        exact = next(v for v in x["variants"] if v["name"] == "exact/map")
        assert exact["rmse"] < min(v["rmse"] for v in x["variants"] if v["method"] == "isotropic")
        truth = x.get("truth") or {}
        assert truth.get("engine", "cycles") == "cycles"  # the truth stays OSL on the CPU


def test_the_sphere_is_shadowed_by_cycles_in_svm_as_the_osl_backend_shadows_it(builtin, tmp_path):
    """The sphere's classic row in SVM (a node material: Cycles' own shadows) against the same
    scene's classic rendered by the OSL backend (its own shadow rays), by the test's own render."""
    out, r = builtin
    x = next(s for s in r["scenes"] if s["name"] == "sphere")["exponents"][0]
    svm = _read(out / "renders" / "sphere" / f"{Variant(x['exponent'], 'classic').stem}.exr")
    got = json.loads(run_bpy(f"""
        import json
        from pathlib import Path
        from perturbed_brdf.harness import scene_build as sb, scenes
        spec = scenes.SCENES["sphere"]
        h = sb.build(spec, Path({str(tmp_path)!r}), resolution={list(svm.shape[1::-1])!r}, samples={r['settings']['samples']},
                     threads=1, map_size=128)
        cases = {{}}
        for backend, engine in (("osl", "cycles"), ("nodes", "svm")):
            mat = sb.add_variant(h, backend, "classic", "exact", "exact", {x['exponent']!r}, backend=backend)
            cases[backend] = json.loads(mat["perturbed_brdf"])["lighting"]["cycles"]
            sb.use(h, mat, False, engine)
            h["scene"].render.filepath = str(Path({str(tmp_path)!r}) / (backend + ".exr"))
            bpy.ops.render.render(write_still=True)
        print(json.dumps(cases))
    """).strip().splitlines()[-1])
    assert got["nodes"].startswith("Cycles shadows: exact") and "OSL" in got["osl"], got
    osl, mine = _read(tmp_path / "osl.exr"), _read(tmp_path / "nodes.exr")
    assert _rel(mine, svm) < 1e-4  # the compare's row is this render
    lit = osl.mean(-1) > 0.02 * np.percentile(osl.mean(-1), 99)
    assert _rel(mine[lit], osl[lit]) < 0.01, _rel(mine[lit], osl[lit])


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("scene_svm")
    blend = d / "scene.blend"
    run_bpy("from inside_blender import scene_file_cases", f"scene_file_cases.build({str(blend)!r}, {str(d / 'x.glb')!r})",
            "runtime.leave_after_gltf_export()")
    _compare("--scene-file", str(blend), "--quick", "--tune", "--methods", "isotropic", "--sines", "exact",
             "--resolution", *map(str, SIZE), "--samples", str(SAMPLES), "--time-budget", "5", "--out", str(d / "report"))
    return {"dir": d, "blend": blend, "out": d / "report",
            "report": json.loads((d / "report" / "results.json").read_text())}


def test_native_is_the_files_own_cycles_svm_render(scene_file):
    r, d = scene_file["report"], scene_file["dir"]
    st, p = r["settings"], r["scene_file"]["prepared"]
    assert st["engine"] == "svm" and p["rendered_in"] == "svm" and st["shading_system"].startswith("SVM")
    call_in_blender("scene_file_cases.svm_render", str(scene_file["blend"]), str(d / "native.exr"), *SIZE, SAMPLES)
    x = r["scenes"][0]["exponents"][0]
    native = _read(scene_file["out"] / next(v for v in x["variants"] if v["name"] == "native")["render"])
    ours = _read(d / "native.exr")
    assert _rel(native, ours) < 0.01, _rel(native, ours)
    classic = _read(scene_file["out"] / x["reference"]["render"])
    assert _rel(classic, ours) > 0.02  # the power check: the twins render otherwise than native
    assert "Cycles SVM" in (scene_file["out"] / "report.md").read_text()


def test_the_tuned_file_holds_node_twins_shadowed_by_cycles(scene_file):
    r, d = scene_file["report"], scene_file["dir"]
    t = r["tuned"]
    assert t["status"] == "ok" and set(t["choice"]) == {"Floor", "Material"}
    again = call_in_blender("scene_file_cases.svm_render", str(scene_file["out"] / "tuned.blend"),
                            str(d / "tuned.exr"), *SIZE, SAMPLES)
    twins = {n: m for n, m in again["materials"].items() if n != "Backdrop"}
    assert len(twins) == 2 and all(m["cycles_surface"] and not m["script"] for m in twins.values()), twins
    assert _rel(_read(d / "tuned.exr"), _read(scene_file["out"] / "renders" / "file" / "tuned.exr")) < 0.01


def test_device_gpu_renders_on_a_gpu_or_refuses_in_one_line_without_one(tmp_path):
    """Where Blender finds no GPU (every machine of this project's), ``--device gpu`` is refused
    before anything renders: one line, exit 2, no output folder; on a GPU the rows render there."""
    from perturbed_brdf.jobs.runner import gpu_probe
    args = [sys.executable, "-m", "perturbed_brdf.cli", "compare", "--quick", "--scene", "disk", "--methods", "exact",
            "--sines", "exact", "--variants", "exact/map", "--no-timing", "--truth-samples", "0", "--device", "gpu"]
    p = subprocess.run(args + ["--out", str(tmp_path / "cycles")], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 2 and "give --engine svm" in p.stderr and not (tmp_path / "cycles").exists(), p.stderr
    p = subprocess.run(args + ["--engine", "svm", "--out", str(tmp_path / "svm")], capture_output=True, text=True,
                       timeout=600, cwd=ROOT)
    if gpu_probe():
        assert p.returncode == 0, p.stderr[-2000:]
        assert json.loads((tmp_path / "svm" / "results.json").read_text())["settings"]["device"] == "GPU"
    else:
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 2 and len(lines) == 1 and "finds no GPU" in lines[0], p.stderr
        assert not (tmp_path / "svm").exists()
