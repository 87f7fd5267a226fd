"""``compare --scene-file FILE --engine eevee --quick --tune`` on the example scene
(``examples/scene_file.py``): node twins, every row rendered in EEVEE with the file's own
settings. Independent reference: the input and the tuned file opened and rendered in EEVEE by
the test's own helper (``inside_blender/scene_file_cases.eevee_render``: the saved settings, only
size, samples and a linear EXR set by hand). Newest Blender only (EEVEE frames under software GL
cost seconds; the scene-file path itself runs on every version in ``test_scene_file.py``):
about 3 min."""
import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import NEWEST, ROOT, call_in_blender, run_bpy
from perturbed_brdf.core import imageio

pytestmark = pytest.mark.skipif(not NEWEST, reason="EEVEE under software GL is slow: the newest Blender only")
SIZE, SAMPLES = (128, 96), 4


@pytest.fixture(scope="module")
def eevee(tmp_path_factory):
    d = tmp_path_factory.mktemp("scene_eevee")
    blend = d / "scene.blend"
    run_bpy("from inside_blender import scene_file_cases", f"scene_file_cases.build({str(blend)!r}, {str(d / 'x.glb')!r})",
            "runtime.leave_after_gltf_export()")
    p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "compare", "--scene-file", str(blend),
                        "--engine", "eevee", "--quick", "--tune", "--methods", "isotropic", "--sines", "exact",
                        "--resolution", *map(str, SIZE), "--samples", str(SAMPLES), "--time-budget", "5",
                        "--out", str(d / "report")], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    return {"dir": d, "blend": blend, "out": d / "report",
            "report": json.loads((d / "report" / "results.json").read_text())}


def _read(path):
    return imageio.read_image(path)[0][..., :3].astype(np.float64)


def _rel(a, b):
    """p99 of |a - b| relative to b, floored at 5 % of b's median (the dark backdrop)."""
    return float(np.percentile(np.abs(a - b) / np.maximum(b, 0.05 * np.median(b)), 99))


def test_native_is_the_file_in_eevee_with_its_own_settings(eevee):
    r, d = eevee["report"], eevee["dir"]
    st, p = r["settings"], r["scene_file"]["prepared"]
    assert st["engine"] == "eevee" and p["rendered_in"] == "eevee" and st["shading_system"] == "nodes (EEVEE)"
    mine = call_in_blender("scene_file_cases.eevee_render", str(eevee["blend"]), str(d / "native.exr"), *SIZE, SAMPLES)
    assert mine["shadows"] and p["eevee"]["shadows"] is True  # the factory default the example keeps
    x = r["scenes"][0]["exponents"][0]
    native = _read(eevee["out"] / next(v for v in x["variants"] if v["name"] == "native")["render"])
    ours = _read(d / "native.exr")
    assert _rel(native, ours) < 0.01, _rel(native, ours)
    classic = _read(eevee["out"] / x["reference"]["render"])
    assert _rel(classic, ours) > 0.02  # the power check: the twins render otherwise than native
    names = [v["name"] for v in x["variants"]]
    assert names == ["native", "isotropic/exact"] and "EEVEE" in (eevee["out"] / "report.md").read_text()


def test_the_tuned_file_holds_node_twins_that_render_in_eevee(eevee):
    r, d = eevee["report"], eevee["dir"]
    t = r["tuned"]
    assert t["status"] == "ok" and set(t["choice"]) == {"Floor", "Material"}
    again = call_in_blender("scene_file_cases.eevee_render", str(eevee["out"] / "tuned.blend"), str(d / "tuned.exr"),
                            *SIZE, SAMPLES)
    twins = {n: m for n, m in again["materials"].items() if n != "Backdrop"}
    assert len(twins) == 2 and all(m["eevee_output"] and not m["script"] for m in twins.values()), twins
    assert _rel(_read(d / "tuned.exr"), _read(eevee["out"] / "renders" / "file" / "tuned.exr")) < 0.01


def test_auto_reads_an_artists_8_bit_normal_map_itself_and_equals_classic_in_eevee(tmp_path):
    """Issue 43's case: both Khronos models (8-bit PNG normal maps, read Linear and mip-mapped by
    EEVEE), every material converted with Auto. Auto reads the artist's map itself (the normal
    layout, renormalized) and is within 2 display levels of classic at p99, with at most 1 % of
    the pixels more than one level off. The power check: the offset map baked to float
    (cos_dxdy, renormalized: Auto's choice before) is more than 10 levels off on every model,
    what EEVEE's 8-bit reads cost a float copy of the same map. At 160 x 120 and 4 samples
    (measured, 2026-12-24: auto at most 1 level and 0.34 %, float 128 and 77 levels; at 8
    samples 0 / 1 level and 119 / 79, a third more CPU)."""
    models = [str(ROOT / "tests" / "data" / "gltf" / f"{m}.glb") for m in ("NormalTangentMirrorTest", "NormalTangentTest")]
    r = call_in_blender("scene_file_cases.auto_in_eevee", models, str(tmp_path), 160, 120, 4)
    for model, got in r.items():
        for m, c in got["chosen"].items():  # the models' maps and the floor's are 8-bit PNGs
            assert c["layout"] == "normal" and c["reads"] == c["normal_map"] and c["filtered"] == "renormalize", c
        auto, old = got["levels"]["auto"], got["levels"]["float"]
        for m, d in auto.items():
            if d:
                assert d["levels_p99"] <= 2 and d["share_over_1_level"] <= 0.01, (model, m, d)
        worst = max(d["levels_p99"] for d in old.values() if d)
        assert worst > 10, (model, old)
