"""The node-group material: same interface as the OSL shader, readable layout, and a reduced
verify-nodes (SVM against the OSL render per pixel; EEVEE against Cycles SVM)."""
import json
import re
import subprocess
import sys

from conftest import ROOT, run_bpy
from perturbed_brdf.core import sines

SHADER = (ROOT / "osl" / "perturbed_brdf.osl").read_text()


def _osl_params():
    sig = SHADER[SHADER.index("shader perturbed_brdf("):SHADER.index("\n{", SHADER.index("shader perturbed_brdf("))]
    ins = re.findall(r"^\s+(?!output)(?:int|float|color|vector|normal)\s+(\w+)\s*=", sig, re.M)
    outs = re.findall(r"^\s+output\s+(?:closure\s+)?(?:int|float|color|vector|normal)\s+(\w+)\s*=", sig, re.M)
    return ins, outs


def test_group_has_the_shaders_interface_and_a_readable_layout():
    out = run_bpy("""
        import json
        from perturbed_brdf.blender import node_group
        g = node_group.build()
        items = [(i.name, i.in_out) for i in g.interface.items_tree if i.item_type == "SOCKET"]
        frames = [n.label for n in g.nodes if n.bl_idname == "NodeFrame"]
        framed = sum(1 for n in g.nodes if n.parent is not None)
        subs = sorted(n.name for n in bpy.data.node_groups)
        print(json.dumps({"ins": [n for n, io in items if io == "INPUT"], "outs": [n for n, io in items if io == "OUTPUT"],
                          "frames": frames, "framed": framed, "nodes": len(g.nodes), "groups": subs}))
    """)
    r = json.loads(out.strip().splitlines()[-1])
    ins, outs = _osl_params()
    assert r["ins"] == ins and r["outs"] == outs
    assert len(r["frames"]) == 5 and all(r["frames"]) and r["framed"] > 0.8 * (r["nodes"] - 2 - 5)
    assert {f"PB sine {m.name}" for m in sines.SINE_METHODS} <= set(r["groups"])


def test_verify_nodes_reduced(tmp_path):
    p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "verify-nodes", "--out", str(tmp_path), "--quick"],
                       capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    r = json.loads((tmp_path / "verify_nodes.json").read_text())
    assert r["backend"] == "nodes" and r["all_pass"] and r["nan_count"] == 0
    assert len({(c["method"], c["sine"], c["sine_dg"]) for c in r["cases"]}) == 1 + 3 * (len(sines.SINE_NAMES) + 1)
    for c in r["cases"]:
        assert c["max_abs_error"] <= 1e-3 + c["exponent"] * 2e-7 and c["pixels"] > 0
        assert c["max_abs_error_vs_core"] <= 1e-3 + c["exponent"] * 2e-7
    ee = r["eevee"]
    assert ee["pass"] and ee["closest"]["max_abs"] <= 4e-3 and ee["closest"]["cycles_mean"] > 0.1
    assert r["unexpressible_sines"] == [] and "devices" in r["gpu"]
    assert "EEVEE against Cycles SVM" in (tmp_path / "verify_nodes.md").read_text()
