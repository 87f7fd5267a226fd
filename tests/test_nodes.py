"""The node-group material: same interface as the OSL shader, readable layout, and a reduced
verify-nodes (SVM against the OSL render per pixel; EEVEE against Cycles SVM)."""
import json
import re
import subprocess
import sys

from conftest import ROOT, run_bpy
from perturbed_brdf.core import sines
from perturbed_brdf.jobs.verify_osl import FILTERED_CASES

SHADER = (ROOT / "osl" / "perturbed_brdf.osl").read_text()


def _osl_params():
    sig = SHADER[SHADER.index("shader perturbed_brdf("):SHADER.index("\n{", SHADER.index("shader perturbed_brdf("))]
    ins = re.findall(r"^\s+(?!output)(?:int|float|color|vector|normal)\s+(\w+)\s*=", sig, re.M)
    outs = re.findall(r"^\s+output\s+(?:closure\s+)?(?:int|float|color|vector|normal)\s+(\w+)\s*=", sig, re.M)
    return ins, outs


def test_group_has_the_shaders_interface_and_a_readable_layout():
    out = run_bpy("""
        import json
        from perturbed_brdf.blender import eevee_shadow, node_group, shadowed_surface
        g = node_group.build()
        items = [(i.name, i.in_out) for i in g.interface.items_tree if i.item_type == "SOCKET"]
        frames = [n.label for n in g.nodes if n.bl_idname == "NodeFrame"]
        framed = sum(1 for n in g.nodes if n.parent is not None)
        subs = sorted(n.name for n in bpy.data.node_groups)
        print(json.dumps({"ins": [n for n, io in items if io == "INPUT"], "outs": [n for n, io in items if io == "OUTPUT"],
                          "frames": frames, "framed": framed, "nodes": len(g.nodes), "groups": subs,
                          "shadows": list(eevee_shadow.NEEDS) + list(shadowed_surface.NEEDS)}))
    """)
    r = json.loads(out.strip().splitlines()[-1])
    ins, outs = _osl_params()
    # the OSL shader's outputs, then those the engines' shadowed surfaces read (nodes only)
    assert r["ins"] == ins and r["outs"][:len(outs)] == outs
    assert sorted(r["outs"][len(outs):]) == sorted(set(r["shadows"]) - set(outs))
    assert len(r["frames"]) == 6 and all(r["frames"]) and r["framed"] > 0.8 * (r["nodes"] - 2 - 6)
    assert {f"PB sine {m.name}" for m in sines.SINE_METHODS} <= set(r["groups"])


def test_specialized_trees_hold_only_what_their_choice_evaluates():
    out = run_bpy("""
        import json
        from perturbed_brdf.blender import node_group, material
        from perturbed_brdf.core import contract
        generic = node_group.node_count(node_group.build())
        rows = {}
        for spec in (node_group.Spec("classic"), node_group.Spec("exact"), node_group.Spec("exact", layout="cos_dxdy"),
                     node_group.Spec("isotropic", "cubic", "cubic", "cos"),
                     node_group.Spec("signed", "lut", "map", "cos_tilt", "point", False)):
            g = node_group.get(spec)
            rows[spec.group_name()] = {"nodes": node_group.node_count(g), "again": node_group.get(spec) == g,
                                       "spec": node_group.spec_of(g) == spec.canonical(),
                                       "ins": [i.name for i in g.interface.items_tree
                                               if i.item_type == "SOCKET" and i.in_out == "INPUT"]}
        # the same choice asked with unused fields changed is the same tree
        same = node_group.get(node_group.Spec("exact", sine_g="cubic")) == node_group.get(node_group.Spec("exact"))
        try:
            node_group.Spec("exact", layout="cos_sin_tilt_x")
            bad = ""
        except ValueError as e:
            bad = str(e)
        print(json.dumps({"generic": generic, "rows": rows, "same": same, "bad": bad}))
    """)
    r = json.loads(out.strip().splitlines()[-1])
    rows = r["rows"]
    selectors = {"Method", "SineG", "SineDg", "Layout", "PerturbDiffuse", "LightType", "UV"}
    for name, row in rows.items():
        assert row["again"] and row["spec"], name
        assert not selectors & set(row["ins"]), (name, row["ins"])
        assert row["nodes"] < r["generic"] / 4, (name, row["nodes"], r["generic"])
    assert "NormalMap" in rows["Perturbed BRDF [classic, sun]"]["ins"]
    assert "OffsetMap" not in rows["Perturbed BRDF [classic, sun]"]["ins"]
    dxdy = rows["Perturbed BRDF [exact exact/map cos_dxdy, sun]"]
    assert "OffsetMapAlpha" not in dxdy["ins"] and "IsotropicSign" not in dxdy["ins"]
    assert dxdy["nodes"] < rows["Perturbed BRDF [exact exact/map cos_sin_tilt, sun]"]["nodes"]
    assert "IsotropicSign" in rows["Perturbed BRDF [isotropic cubic/cubic cos, sun]"]["ins"]
    assert r["same"] and "unknown Layout 'cos_sin_tilt_x'" in r["bad"]


def _case_count() -> int:
    # every sine in both places, plus sin dg from the map in each layout the method can use:
    # isotropic all six, signed and exact the four with a tilt; classic one case
    # then the filter-aware variants' cases (verify_osl.FILTERED_CASES)
    return 1 + (len(sines.SINE_NAMES) + 6) + 2 * (len(sines.SINE_NAMES) + 4) + len(FILTERED_CASES)


def test_verify_nodes_reduced(tmp_path):
    p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "verify-nodes", "--out", str(tmp_path), "--quick"],
                       capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    r = json.loads((tmp_path / "verify_nodes.json").read_text())
    assert r["backend"] == "nodes" and r["all_pass"] and r["nan_count"] == 0
    assert len({(c["method"], c["sine"], c["sine_dg"], c["layout"], c["filtered"]) for c in r["cases"]}) == _case_count()
    assert len(r["node_counts"]) == _case_count()  # one specialized tree per case
    for c in r["cases"]:
        assert c["max_abs_error"] <= 1e-3 + c["exponent"] * 2e-7 and c["pixels"] > 0
        assert c["max_abs_error_vs_core"] <= 1e-3 + c["exponent"] * 2e-7
    ee = r["eevee"]
    assert ee["pass"] and ee["closest"]["max_abs"] <= 4e-3 and ee["closest"]["cycles_mean"] > 0.1
    assert r["unexpressible_sines"] == [] and "devices" in r["gpu"]
    assert "EEVEE against Cycles SVM" in (tmp_path / "verify_nodes.md").read_text()


def test_verify_nodes_generic_group(tmp_path):
    p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "verify-nodes", "--out", str(tmp_path), "--quick",
                        "--generic", "--no-eevee"], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    r = json.loads((tmp_path / "verify_nodes.json").read_text())
    assert r["backend"] == "nodes_generic" and r["all_pass"] and r["nan_count"] == 0 and not r["node_counts"]
    assert len({(c["method"], c["sine"], c["sine_dg"], c["layout"], c["filtered"]) for c in r["cases"]}) == _case_count()
    for c in r["cases"]:
        assert c["max_abs_error"] <= 1e-3 + c["exponent"] * 2e-7 and c["pixels"] > 0
