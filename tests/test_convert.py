"""Convert Materials on real assets (tests/inside_blender/convert_cases.py): the Khronos
normal-mapping models imported with Blender's own glTF importer, converted, against Cycles'
own Diffuse BSDF fed by the model's textures and its own Normal Map node; textures that vary;
the original kept, switched back and forth, saved and rendered without the add-on; every case
the converter refuses."""
import json

import numpy as np
import pytest

from conftest import call_in_blender, run_bpy
from perturbed_brdf.core import pbr

MODELS = ("NormalTangentTest", "NormalTangentMirrorTest")


@pytest.mark.parametrize("backend", ["osl", "nodes"])
@pytest.mark.parametrize("model", MODELS)
def test_a_converted_khronos_model_is_blenders_normal_map_node_and_diffuse_bsdf(tmp_path, model, backend):
    # the bar: within 1 % per lit pixel at p99 (mirrored UV cells included)
    r = call_in_blender("convert_cases.khronos_diffuse", model, backend, str(tmp_path))
    assert r["r"] == ["FINISHED"] and r["lamps"] == ["Sun", "Point"], r
    c = r["cmp"]
    assert c["lit"] > 3000, c  # the model fills the frame: the comparison has pixels to judge
    assert c["p99_rel"] < 0.01 and c["over_1pct"] <= 0.001 * c["lit"], c
    rec = r["record"]
    assert rec["from"] == r["original"] and rec["normal_strength"] == 1.0
    assert set(rec["textured"]) == {"Base Color", "Metallic", "Roughness"}  # linked, not copied


def test_the_comparison_sees_shadows_and_scale_it_does_not_model(tmp_path):
    # power: the same comparison with the lamps' shadows on, on the node backend (which cannot
    # trace them), is far off; so the agreement above is not a comparison that cannot fail
    r = call_in_blender("convert_cases.khronos_diffuse", MODELS[0], "nodes", str(tmp_path), (1.0, 1.0, 1.0), True)
    assert r["cmp"]["p99_rel"] > 0.1, r["cmp"]


@pytest.mark.parametrize("which", ["Roughness", "Metallic"])
def test_a_textured_roughness_or_metallic_changes_the_render_exactly_where_it_changes(tmp_path, which):
    got = {mode: call_in_blender("convert_cases.checker_plane", str(tmp_path / mode), which, mode)
           for mode in ("checker", "low", "high")}
    assert all(g["r"] == ["FINISHED"] for g in got.values())
    assert got["checker"]["textured"] == [which] and got["low"]["textured"] == []
    px = {k: np.asarray(v["px"]) for k, v in got.items()}
    # the mask, computed here: a 4 x 4 checker over 64 x 64 pixels, 0.75 where (i + j) is odd
    cells = (np.arange(4)[:, None] + np.arange(4)[None, :]) % 2
    high = np.kron(cells, np.ones((16, 16))).astype(bool)
    assert np.abs(px["low"] - px["high"]).mean() > 0.01  # the two values render differently
    assert np.abs(px["checker"] - px["low"])[~high].max() < 1e-5
    assert np.abs(px["checker"] - px["high"])[high].max() < 1e-5


@pytest.mark.parametrize("backend", ["osl", "nodes"])
def test_use_original_and_back_is_lossless_and_the_file_renders_without_the_add_on(tmp_path, backend):
    r = call_in_blender("convert_cases.round_trip", str(tmp_path), backend)
    assert all(x == ["FINISHED"] for x in r["r"]), r
    assert r["twins"] == ["Material (Perturbed BRDF)"] and r["n_new"] == 1  # shared: converted once
    assert all(v == ["Material (Perturbed BRDF)", "Plain"] for v in r["slots"].values()), r["slots"]
    assert r["orig_slots"] == ["Material", "Plain"]
    # a file saved with only its lamp selected: the selection switches nothing, object_names does
    assert all(v[0] == "Material (Perturbed BRDF)" for v in r["selected"].values()), r["selected"]
    assert all(v[0] == "Material" for v in r["named"].values()), r["named"]
    assert r["r_missing"] == ["Error: no object named 'NoSuchObject'"], r["r_missing"]
    assert r["same_tree"] and r["kept_same"] and r["plain_same"]  # untouched, and in the saved file
    assert r["converted_vs_back"] == 0.0 and r["converted_vs_reopened"] == 0.0
    assert r["converted_vs_original"] > 1e-4 and r["converted_mean"] > 0.02  # the switch does something
    farm = run_bpy(f"""
        from inside_blender import convert_cases
        import perturbed_brdf.blender.addon as addon
        assert not addon._registered
        convert_cases.render_file({r["path"]!r}, {str(tmp_path / "farm.exr")!r})
    """)
    assert "Traceback" not in farm
    from perturbed_brdf.core import imageio
    a, _ = imageio.read_image(r["converted"])
    b, _ = imageio.read_image(tmp_path / "farm.exr")
    assert np.abs(a[..., :3] - b[..., :3]).max() < 1e-6


def test_what_cannot_be_converted_is_named_in_one_line_and_left_untouched(tmp_path):
    out = run_bpy(f"""
        import json
        from inside_blender import convert_cases
        print("CALL-RESULT " + json.dumps(convert_cases.unsupported({str(tmp_path)!r})))
    """)
    r = json.loads(next(x for x in out.splitlines() if x.startswith("CALL-RESULT "))[len("CALL-RESULT "):])
    assert r["r"] == ["CANCELLED"] and r["new_materials"] == 0 and r["new_images"] == 0
    assert all(r["same"].values()) and all(k == v for k, v in r["slots"].items()), r
    lines = out.split("CONVERT", 1)[1].split("DONE", 1)[0].splitlines()
    for kind in r["same"]:
        said = [x for x in lines if f"left '{kind}' as it is:" in x]
        assert len(said) == 1, (kind, lines)
    assert "Traceback" not in out


def test_the_pbr_mapping_at_its_limits():
    # exponent: smooth surfaces clamp at 10 000, rough ones at 1; monotonic in between
    r = np.linspace(0.0, 1.0, 1001)
    n = pbr.exponent(r)
    assert n[0] == pbr.N_MAX and n[-1] == pbr.N_MIN and np.all(np.diff(n) <= 0)
    assert pbr.exponent(0.5) == pytest.approx(2 / 0.5 ** 4 - 2)
    # Principled's dielectric F0: IOR 1.5 at level 0.5 is 0.04; metals reflect their base colour
    f0 = pbr.dielectric_f0(1.5, 0.5, np.ones(3))
    assert np.allclose(f0, 0.04)
    base = np.array([0.9, 0.6, 0.2])
    assert np.allclose(pbr.specular_colour(base, 1.0, 1.5, 0.5, np.ones(3), 0.0), base)
    assert np.allclose(pbr.diffuse_colour(base, 1.0), 0.0) and np.allclose(pbr.diffuse_colour(base, 0.0), base)
    # normalization: the specular colour grows as (n + 8) / 8
    assert np.allclose(pbr.specular_colour(base, 0.0, 1.5, 0.5, np.ones(3), 992.0), 0.04 * 125)


@pytest.mark.parametrize("strength,backend", [(0.5, "osl"), (2.0, "nodes")])
def test_the_normal_map_nodes_strength_is_honoured(tmp_path, strength, backend):
    # the offset map (and the classic image, rewritten) carry the node's strength as Blender
    # applies it; before, the converted material had strength 1 whatever the node said
    r = call_in_blender("convert_cases.khronos_diffuse", MODELS[0], backend, str(tmp_path), (1.0, 1.0, 1.0),
                        False, strength)
    c = r["cmp"]
    assert r["record"]["normal_strength"] == strength
    assert c["lit"] > 3000 and c["p99_rel"] < 0.01 and c["over_1pct"] <= 0.005 * c["lit"], c


def _cli(*args, cwd=None):
    import subprocess
    import sys
    return subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "convert", *map(str, args)],
                          capture_output=True, text=True, timeout=600, cwd=cwd)


def test_the_convert_command_plans_converts_and_never_replaces_what_is_not_ours(tmp_path):
    from conftest import ROOT
    glb = ROOT / "tests" / "data" / "gltf" / "NormalTangentMirrorTest.glb"
    out = tmp_path / "mirror.blend"
    p = _cli(glb, "-o", out, "--backend", "nodes")
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    said = [x for x in p.stdout.splitlines() if x.startswith(("converted ", "left "))]
    assert said == ["converted 'Material' -> 'Material (Perturbed BRDF)'"], p.stdout[-2000:]
    assert "[1/1] NormalTangentTest_low" in p.stdout  # the progress line
    # no temporary left, and no map baked: Auto's exact twin reads the model's own 8-bit normal
    # map (the normal layout), which EEVEE filters as it filters classic's
    maps = sorted(x.name for x in tmp_path.iterdir())
    assert maps == ["mirror.blend"], maps
    before = out.read_bytes()
    # again: refused (an earlier output), and with --force replaced
    p = _cli(glb, "-o", out)
    assert p.returncode == 2 and "use --force" in p.stderr and out.read_bytes() == before
    assert _cli(glb, "-o", out, "--force").returncode == 0
    # the output is never the input, and a file that is not ours is never replaced
    p = _cli(out, "-o", out)
    assert p.returncode == 2 and "is the input" in p.stderr
    other = tmp_path / "other.blend"
    other.write_bytes(b"not ours")
    p = _cli(out, "-o", other)
    assert p.returncode == 2 and "not written by perturbed-brdf" in p.stderr and other.read_bytes() == b"not ours"
    folder = tmp_path / "two"
    folder.mkdir()
    (folder / "Image_1_offset_cos_dxdy.exr").write_bytes(b"a user's file")
    p = _cli(glb, "-o", folder / "x.blend", "--method", "isotropic")  # a method whose twin bakes its map
    assert p.returncode == 2 and "not a map baked by perturbed_brdf" in p.stderr
    assert not (folder / "x.blend").exists()
    # the converted file holds both materials, the twin in the slot
    r = run_bpy(f"""
        bpy.ops.wm.open_mainfile(filepath={str(out)!r})
        ob = bpy.data.objects["NormalTangentTest_low"]
        print("RESULT", sorted(bpy.data.materials.keys()), ob.material_slots[0].material.name)
    """)
    assert "RESULT ['Material', 'Material (Perturbed BRDF)'] Material (Perturbed BRDF)" in r


@pytest.mark.parametrize("backend", ["osl", "nodes"])
@pytest.mark.parametrize("model,scale", [(MODELS[0], (2.0, 1.0, 1.0)), (MODELS[1], (1.0, 2.5, 0.6))])
def test_an_unevenly_scaled_object_matches_blenders_normal_map_node(tmp_path, model, scale, backend):
    # issue 20: Blender's Normal Map node applies the map in object space; the material worked
    # in a world frame, p99 50 % off on the model scaled (2, 1, 1); now the frame is measured
    # with Blender's own node (ObjectScale), for the classic and the exact method (whose offset
    # map is interpolated unlike the normal map it came from: 1.1 % p99 at (1, 2.5, 0.6))
    bars = {"classic": 0.01, "exact": 0.02}
    got = call_in_blender("convert_cases.khronos_diffuse_methods", model, backend, str(tmp_path), scale, list(bars))
    for method, bar in bars.items():
        r = got[method]
        c = r["cmp"]
        assert r["object_scale"] is True
        assert c["lit"] > 1500 and c["p99_rel"] < bar and c["over_1pct"] <= bar * c["lit"], (method, c)


def test_shadows_on_a_low_poly_model_match_cycles_on_osl(tmp_path):
    # the node backend's "terminator" error on real meshes was its missing shadows (the test
    # above shows it); the OSL backend traces them and matches Cycles' own
    r = call_in_blender("convert_cases.khronos_diffuse", MODELS[0], "osl", str(tmp_path), (1.0, 1.0, 1.0), True)
    c = r["cmp"]
    assert c["p99_rel"] < 0.01 and c["over_1pct"] <= 0.005 * c["lit"], c


def test_the_object_menu_offers_convert_and_the_switch():
    # F3 search finds menu entries: the Object menu holds Convert and the two switches
    out = run_bpy("""
        import perturbed_brdf
        from perturbed_brdf.blender import panels
        perturbed_brdf.register()
        print("RESULT", panels.draw_object_menu in bpy.types.VIEW3D_MT_object._dyn_ui_initialize())
        perturbed_brdf.unregister()
        print("AFTER", panels.draw_object_menu in bpy.types.VIEW3D_MT_object._dyn_ui_initialize())
    """)
    assert "RESULT True" in out and "AFTER False" in out


@pytest.mark.parametrize("backend", ["osl", "nodes"])
def test_emission_is_added_and_alpha_kept(tmp_path, backend):
    r = call_in_blender("convert_cases.emission_and_alpha", str(tmp_path), backend)
    assert r["r"] == ["FINISHED"] and r["added"] == ["emission", "alpha"]
    assert np.allclose(r["mean"], [0.2, 0.4, 0.6], atol=1e-4) and r["spread"] < 1e-5, r


def test_the_twin_reads_its_map_with_the_artists_interpolation_and_says_so(tmp_path):
    """Linear, Cubic, Closest and Smart: the offset map's nodes read as the artist's normal map
    did, the record names it, and Closest (nothing blended) asks nothing of a filtered map; the
    record keeps the map's neighbours (the wavy map's: a few degrees, most at its wrapped border)."""
    r = call_in_blender("convert_cases.interpolations", str(tmp_path))
    for interp, g in r.items():
        assert g["r"] == ["FINISHED"] and g["reads"] == [interp] and g["record"] == interp, (interp, g)
        assert 1 < g["neighbours"]["max_deg"] < 10, g["neighbours"]
    assert r["Closest"]["filtered"] == "none" and "Closest" in r["Closest"]["reason"]
