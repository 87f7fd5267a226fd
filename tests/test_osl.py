"""The OSL shader: generated header up to date, selectors in the core's order, compiles with
the pip bpy module, and renders what the core predicts (a reduced verify-osl)."""
import json
import statistics
import re
import subprocess
import sys

import numpy as np
import pytest

from conftest import NEWEST, ROOT, run_bpy
from perturbed_brdf.core import bake, brdf, codegen, osl_source, sines

SHADER = ROOT / "osl" / osl_source.SHADER_NAME


@pytest.mark.parametrize("name", osl_source.HEADER_NAMES)
def test_generated_header_is_up_to_date(name):
    committed = (ROOT / "osl" / name).read_text(encoding="utf-8")
    assert committed == codegen.HEADERS[name](), \
        f"osl/{name} is stale: python -m perturbed_brdf.core.osl_source --write"


def test_inlined_source_is_self_contained():
    src = osl_source.shader_source()
    assert not re.search(r"^\s*#\s*include", src, re.M)
    assert "float pb_sin_from_cos(float c, int method)" in src
    assert src.count("#define PB_CONTRACT_H") == 1  # pb_sines.h includes it too: inlined once


def _defines() -> dict[str, str]:
    text = (ROOT / "osl" / "pb_contract.h").read_text()
    return dict(re.findall(r"^#define (\w+) (.+)$", text, re.M))


@pytest.mark.parametrize("param,names", [
    ("Method", brdf.METHODS), ("SineG", sines.SINE_NAMES),
    ("SineDg", sines.SINE_NAMES + (brdf.SINE_DG_FROM_MAP,)),
    ("Layout", tuple(bake.LAYOUTS)), ("LightType", ("sun", "point", "spot", "area")),
    ("Radiometry", ("blender", "paper")), ("BumpCorrection", ("ggx", "chiang", "none")),
    ("Filtered", ("none", "renormalize", "toksvig"))])
def test_selector_constants_and_help_follow_the_core_order(param, names):
    d = _defines()
    for i, n in enumerate(names):
        prefix = "PB_SINE" if param.startswith("Sine") else {"Method": "PB_METHOD", "Layout": "PB_LAYOUT",
                                                              "LightType": "PB_LIGHT",
                                                              "Radiometry": "PB_RADIOMETRY",
                                                              "BumpCorrection": "PB_BUMP",
                                                              "Filtered": "PB_FILTERED"}[param]
        assert d[f"{prefix}_{n.upper()}"] == str(i)
    listed = re.findall(r"(\d+) ([a-z0-9_]+)", d[f"PB_HELP_{param.upper()}"].split(":")[-1])
    assert [(int(i), n) for i, n in listed] == list(enumerate(names))


def test_the_shader_and_the_node_builder_type_no_selector_number():
    # Every selector comparison goes through a generated constant: no `Layout == 2`.
    shader = SHADER.read_text()
    selectors = ("Method", "SineG", "SineDg", "Layout", "LightType", "method", "layout")
    found = re.findall(rf"\b({'|'.join(selectors)})\s*(?:==|!=|>=|<=|<|>)\s*\d", shader)
    assert not found, found
    for param in ("Method", "SineG", "SineDg", "Layout", "LightType"):
        assert re.search(rf"int {param} = PB_DEFAULT_{param.upper()}\b", shader), param
    nodes = (ROOT / "addon" / "perturbed_brdf" / "blender" / "node_group.py").read_text()
    assert not re.findall(r'gi\["(?:Method|SineG|SineDg|Layout|LightType)"\],\s*\d', nodes)
    assert not re.findall(r'\("(?:Method|SineG|SineDg|Layout|LightType)", "NodeSocketInt", \d', nodes)


def test_shader_compiles_cleanly_and_the_script_node_gets_every_socket():
    text = SHADER.read_text()
    signature = text[text.index("shader perturbed_brdf("):text.index("\n{", text.index("shader perturbed_brdf("))]
    params = re.findall(r"^\s+(?:output\s+)?(?:closure\s+)?(?:int|float|color|vector|normal)\s+(\w+)\s*=",
                        signature, re.M)
    out = run_bpy("""
        import json, os, tempfile
        from perturbed_brdf.core import osl_source
        from perturbed_brdf.blender import material
        tempfile.tempdir = tempfile.mkdtemp()  # this process's own: what the script node leaves there
        bpy.context.scene.render.engine = "CYCLES"  # whose update of a script node compiles it too
        c = runtime.compile_osl(osl_source.shader_source())
        mat, node = material.osl_material("t")
        print(json.dumps({"ok": c.ok, "log": c.log, "inputs": [s.identifier for s in node.inputs],
                          "outputs": [s.identifier for s in node.outputs], "left": os.listdir(tempfile.tempdir),
                          "embedded": node.mode == "INTERNAL" and node.script.as_string() == osl_source.shader_source()}))
    """)
    r = json.loads(out.strip().splitlines()[-1])
    assert r["ok"] and r["log"] == "", r["log"]
    assert r["left"] == []  # Cycles' update leaves the .oso it compiled; ours removes it
    assert r["embedded"]
    assert r["inputs"] + r["outputs"] == params
    assert r["outputs"] == ["Emission", "Radiance", "CosG", "ShadingNormal"]


def test_broken_shader_reports_the_compiler_error():
    out = run_bpy("""
        import json
        c = runtime.compile_osl("shader broken(output float X = 0) { X = undefined_thing; }")
        mat = bpy.data.materials.new("b")
        from perturbed_brdf.blender import material
        m, tree = material.new_material("b")
        try:
            runtime.script_node(tree, "shader const(output float X = 0) { X = nope; }", "b.osl")
            raised = ""
        except runtime.ScriptError as e:
            raised = str(e)
        print(json.dumps({"ok": c.ok, "log": c.log, "raised": raised}))
    """)
    r = json.loads(out.strip().splitlines()[-1])
    assert not r["ok"] and "undefined_thing" in r["log"]
    assert "failed to compile" in r["raised"]


def test_verify_osl_reduced(tmp_path):
    """Every method x sine, three views, exponents 1 to 10 000, quick pattern."""
    p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "verify-osl", "--out", str(tmp_path),
                        "--quick"], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    r = json.loads((tmp_path / "verify_osl.json").read_text())
    assert r["all_pass"] and r["nan_count"] == 0
    combos = {(c["method"], c["sine"], c["sine_dg"]) for c in r["cases"]}
    assert len(combos) == 1 + 3 * (len(sines.SINE_NAMES) + 1)
    # sin dg from the map in every layout a method can use (isotropic: all six)
    layouts = {(c["method"], c["layout"]) for c in r["cases"] if c["sine_dg"] == "map"}
    assert {lay for m, lay in layouts if m == "isotropic"} == set(bake.LAYOUTS)
    assert {lay for m, lay in layouts if m == "exact"} == {"cos_tilt", "cos_sin_tilt", "cos_dxdy", "normal"}
    assert {c["exponent"] for c in r["cases"]} == {1.0, 50.0, 1000.0, 10000.0}
    for c in r["cases"]:
        assert c["pixels"] > 0 and c["max_abs_error"] <= 1e-4 + c["exponent"] * 1e-7
    nm = {(x["mesh"], x["tangent_sign"]): x for x in r["normal_map_node"]}
    assert nm[("uv_sphere", 0.0)]["p99_deg"] <= 0.5 and nm[("uv_sphere", 0.0)]["pixels"] > 5000
    assert nm[("mirrored_uv", 0.0)]["p99_deg"] <= 0.5
    assert nm[("mirrored_uv", 1.0)]["p99_deg"] > 10  # a fixed sign is wrong on the mirrored half
    assert r["normal_map_pass"]
    md = (tmp_path / "verify_osl.md").read_text()
    assert md.count("\n| ") == len(r["cases"]) + 1 + len(nm) + 1


def test_the_comparison_has_power():
    """The same render compared with another method's prediction must fail the tolerance,
    and a wrong bitangent sign must be caught on the tilt-dependent methods."""
    out = run_bpy("""
        import json
        import numpy as np
        from perturbed_brdf.blender import material
        from perturbed_brdf.harness import pattern_scene
        from perturbed_brdf.harness import patterns
        from perturbed_brdf.jobs import verify_osl as vo
        pat = patterns.build(exponents=(50.0,), **vo.quick_pattern())
        ps = pattern_scene.build(pat)
        ln = lambda tree: vo._light_node(tree, ps)
        mat, node = material.osl_material("m", offset_image=ps.images["offset"], closest=True,
            links={"LightVector": lambda t: ln(t).outputs["Color"], "Exponent": lambda t: ln(t).outputs["Alpha"]},
            sockets={"Ambient": 0.05, "DiffuseColor": (0.6, 0.5, 0.4), "SpecularColor": (1, 0.9, 0.8)})
        ps.plane.data.materials.append(mat)
        V = ps.camera("top")
        r, c, valid = ps.texel_index()
        idx = (r[valid], c[valid])
        for k, v in material.settings_to_sockets("signed", "exact", "map", radiometry="paper").items():
            material.set_input(node, k, v)
        got = pattern_scene.sc.render(ps.scene)[valid]
        err = lambda **kw: float(np.abs(got - patterns.expected(pat, view=V, texel_index=idx, **vo.MATERIAL, **kw)).max())
        print(json.dumps({"right": err(method="signed"), "isotropic": err(method="isotropic"),
                          "flipped_b": err(method="signed", bitangent_sign=-1.0)}))
    """)
    r = json.loads(out.strip().splitlines()[-1])
    assert r["right"] <= 1.05e-4
    assert r["isotropic"] > 1e-2 and r["flipped_b"] > 1e-2


@pytest.mark.skipif(not NEWEST, reason="the bench's timing and arithmetic are version-independent (verify-osl "
                    "checks the shaders on every Blender): the newest only")
def test_bench_osl_quick_report_is_consistent(tmp_path):
    p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "bench-osl", "--out", str(tmp_path), "--quick",
                        "--sines", "exact", "heron2", "--formats", "exr", "png8", "--stress", "5"],
                       capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    r = json.loads((tmp_path / "bench_osl.json").read_text())
    by = {v["name"]: v for v in r["variants"]}
    clock = r["primary_clock"]

    def per_sample(m):  # the slope, refitted with numpy
        return float(np.polyfit(m["counts"], m[clock], 1)[0])
    for fmt in ("exr", "png8"):
        assert by[f"classic {fmt}"].get("ratio_to_classic", 1.0) == 1.0
        for layout in ("normal", "cos", "cos_tilt", "cos_sin_tilt", "cos_dxdy"):
            assert by[f"fetch {layout} {fmt}"]["median_s"] > 0
    assert r["timing"]["rounds"] == r["settings"]["repeats"] == 1 and r["timing"]["load"]["measured"]
    for v in r["variants"]:
        sfx = {"osl": "", "svm": " svm", "svm_generic": " svm-generic"}[v["backend"]]
        ref = f"classic {v['format']}{' svm' if sfx else ''}"
        n = len(v["measurements"])
        assert len(v["times_s"]) == n and (n == 1 if v["name"] != ref else n > 1)  # R V R V' R ...
        # both node kinds are timed against SVM's specialized classic, paired with the sweeps around them
        if v["kind"] == "method" and v["name"] != ref:
            m, c = v["measurements"][0], by[ref]["measurements"]
            want = per_sample(m) / (0.5 * (per_sample(c[m["before"]]) + per_sample(c[m["after"]])))
            assert abs(v["ratio_to_classic"] - want) < 1e-9
        base = v["name"][:len(v["name"]) - len(sfx)]
        for key, twin in (("ratio_svm_to_osl", base), ("ratio_to_specialized", base + " svm"),
                          ("ratio_to_normal_map_node", f"classic normal-map-node {v['format']} svm")):
            if sfx and v["kind"] != "stress" and key in v:
                want = statistics.median(per_sample(m) for m in v["measurements"]) / statistics.median(
                    per_sample(m) for m in by[twin]["measurements"])
                assert abs(v[key] - want) < 1e-9, (v["name"], key)
        if v["backend"] == "svm" and v["kind"] == "method":
            assert 20 < v["nodes"] < 200, v["name"]  # a specialized tree: a few dozen nodes
    generic = [v for v in r["variants"] if v["backend"] == "svm_generic"]
    assert generic and all("ratio_to_specialized" in v for v in generic if v["median_s"] > 0)
    assert {x["sine"] for x in r["stress"]} == {"exact", "heron2"} and r["stress_repeats"] == [1, 5]
    assert {"isotropic/heron2 exr", "signed/heron2 exr", "exact/heron2 exr", "exact/map png8"} <= set(by)
    assert "ratio to exact" in (tmp_path / "bench_osl.md").read_text()


def test_packed_maps_are_read_unfiltered_in_osl_file_maps_are_mipmapped(tmp_path):
    """Exact equals classic per texel; in perspective (minified) with Closest textures that
    holds for packed maps, while OSL's OpenImageIO texture system mip-maps file maps."""
    out = run_bpy(f"WORK = {str(tmp_path)!r}", """
        import json
        from pathlib import Path
        from perturbed_brdf.harness import scene_build as sb, scene as sc
        from perturbed_brdf.harness import scenes, metrics
        h = sb.build(scenes.SCENES["disk"], Path(WORK), resolution=(128, 96), samples=1, threads=2, map_size=128)
        h["scene"].cycles.filter_width = 0.01
        res = {}
        for packed in (True, False):
            imgs = list(h["maps"].values()) + [h["normal"]]
            for im in imgs:
                if packed and not im.packed_file:
                    im.pack()
                if not packed and im.packed_file:
                    im.unpack(method="USE_ORIGINAL")
            m1 = sb.add_variant(h, f"c{packed}", "classic", "exact", "exact", 20.0)
            m2 = sb.add_variant(h, f"e{packed}", "exact", "exact", "map", 20.0)
            for m in (m1, m2):
                for n in m.node_tree.nodes:
                    if n.bl_idname == "ShaderNodeTexImage":
                        n.interpolation = "Closest"
            sb.use(h, m1); a = sc.render(h["scene"])
            sb.use(h, m2); b = sc.render(h["scene"])
            res[str(packed)] = metrics.rmse(a, b)
        print(json.dumps(res))
    """)
    r = json.loads(out.strip().splitlines()[-1])
    assert r["True"] < 1e-5
    assert r["False"] > 1e-3
