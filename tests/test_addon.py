"""The Blender add-on, headless with the pip bpy module: register cycle, bake -> material ->
lamps -> render against the core, a self-contained .blend rendered without the add-on, the
extension zip, and every bad input (clear report, nothing changed)."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import BPY_VERSION, ROOT, call_in_blender, run_bpy
from perturbed_brdf.core import bake, brdf, imageio, lamps

# The scene every end-to-end test starts from (tests/inside_blender/addon_scene.py), and the
# render settings whose pixels are compared.
SETUP = """
import json, math
import numpy as np
from inside_blender.addon_scene import bumps_scene
scene, plane, s = bumps_scene(OUT)
"""
CYCLES = """
from inside_blender.addon_scene import exact_cycles
exact_cycles(scene)
"""


def _last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def _read(path):
    px, _ = imageio.read_image(path)
    return px[..., :3].astype(np.float64)


def _predict(map_path, light_dir, exponent, strength, diffuse, specular, ambient, bump_correction):
    """The core's radiance per texel for a sun of irradiance ``strength`` (W/m^2) along
    ``light_dir``, seen from +z (file rows): the lobes scale by E / pi (a Lambert BRDF's 1/pi),
    the diffuse by Cycles' bump correction of this Blender (recorded on the material)."""
    texels, meta = bake.load_offset_map(map_path)
    shape = texels.cos.shape
    n = np.broadcast_to(np.array([0.0, 0.0, 1.0]), shape + (3,))
    t = np.broadcast_to(np.array([1.0, 0.0, 0.0]), shape + (3,))
    L = np.broadcast_to(np.asarray(light_dir, float), shape + (3,))
    sh = brdf.shade("exact", normal=n, tangent=t, light=L, view=n, texels=texels, exponent=exponent,
                    sine_dg="map", dtype=np.float64)
    g = lamps.bump_shadowing(L[..., 2], texels.cos, sh.cos_q, bump_correction)
    sh = brdf.Shading(sh.cos_g, sh.cos_q, sh.specular, sh.diffuse * g)
    return brdf.radiance(sh, strength=strength / np.pi, diffuse_color=diffuse, specular_color=specular,
                         ambient=ambient, dtype=np.float64)


def test_register_unregister_register_leaves_nothing_behind():
    out = run_bpy("""
        import json
        import perturbed_brdf
        from perturbed_brdf.blender import addon
        names = [c.__name__ for c in addon.CLASSES]
        state = lambda: [c.is_registered for c in addon.CLASSES] + [hasattr(bpy.types.Scene, "perturbed_brdf")]
        perturbed_brdf.register()
        during = state()
        perturbed_brdf.unregister()
        after = state()
        perturbed_brdf.register()
        again = bpy.ops.perturbed_brdf.bake_offset_map.poll()
        perturbed_brdf.unregister()
        print(json.dumps({"during": during, "after": after, "again": again, "n": len(names)}))
    """)
    r = _last_json(out)
    assert r["n"] >= 7 and all(r["during"]) and not any(r["after"]) and r["again"]


def test_every_setting_and_operator_speaks_plainly_and_the_defaults_are_the_measured_ones():
    """Artists meet the panel: every property and enum item has a tooltip of its own and a label
    that is not its identifier; the two Use buttons and Create Material's backends have their
    own tooltips; the bake's defaults are cos_dxdy and strength 4; the budget shows in levels."""
    r = call_in_blender("addon_cases.words")
    seen = 0
    for group in [r["settings"], *(o["props"] for o in r["operators"].values())]:
        for p in group:
            assert p["description"].strip() and p["label"] != p["id"], p
            for ident, label, desc in p["items"]:
                assert desc.strip() and label != ident and "_" not in label, (p["id"], ident, label)
                seen += 1
    assert seen > 40  # every layout, format, method, sine, filter, edge and backend
    labels = {i[0]: i[1] for p in r["settings"] if p["id"] == "layout" for i in p["items"]}
    assert labels["cos_dxdy"] == "Offset and Tilt (3 channels)"
    for op in r["operators"].values():
        assert all(t.strip() for t in op["tips"]) and len(set(op["tips"])) == len(op["tips"]), op
    assert len(r["operators"]) == 5
    use = r["operators"]["perturbed_brdf.use_material"]["tips"]
    assert "artist's own material" in use[1] and "Perturbed BRDF material again" in use[2]
    osl, nodes = r["create_tips"]
    assert "OSL" in osl and "OSL" not in nodes and "node tree" in nodes
    assert r["defaults"] == {"layout": "cos_dxdy", "strength": 4.0, "budget_levels": 0.5}


def test_wire_lights_takes_the_selection_in_either_order(tmp_path):
    """Blender's habit: the lamps selected and the mesh active, or the mesh selected and a lamp
    active; every selected mesh with a Perturbed BRDF material is wired, others are left; with
    nothing that fits, one line says what to select."""
    r = call_in_blender("addon_cases.wire_lights_by_selection", str(tmp_path))
    assert r["lamps then mesh"] == {"result": ["FINISHED"], "plane": ["Point"], "other": []}
    assert r["mesh then lamp"] == {"result": ["FINISHED"], "plane": ["Sun"], "other": []}
    assert r["several meshes"] == {"result": ["FINISHED"], "plane": ["Point"], "other": ["Point"]}
    for case in ("only a lamp", "a mesh without ours"):
        assert "select the mesh" in r[case]["result"] and r[case]["plane"] == ["Point"], r[case]
    assert r["plain untouched"]


def test_bake_and_convert_work_in_an_unsaved_file_and_the_maps_travel_with_it(tmp_path):
    """A new artist's first file is unsaved: Bake and Convert pack their maps into it; saved,
    reopened and unpacked, the maps are written beside the .blend. With Pack Maps off, the bake
    says how to choose a folder (and changes nothing)."""
    r = call_in_blender("addon_cases.bake_and_convert_in_an_unsaved_file", str(tmp_path))
    assert r["bake"] == r["material"] == r["convert"] == ["FINISHED"], r
    assert r["baked"]["packed"] and r["baked"]["filepath"].startswith("//"), r["baked"]
    assert r["twin_maps"] and r["twins_packed"]
    assert "first.blend" in r["written"] and any(f.startswith("bumps_offset") for f in r["written"]), r["written"]
    assert "Pack Maps" in r["refused"] and "Output Folder" in r["refused"], r["refused"]
    # the temporary folders the maps were packed out of are gone once Blender has quit
    assert r["unsaved_folders"] and not [f for f in r["unsaved_folders"] if os.path.exists(f)], r["unsaved_folders"]


@pytest.mark.parametrize("backend", ["osl", "nodes"])
def test_bake_material_sun_render_matches_the_core_and_follows_the_sun(tmp_path, backend):
    r = call_in_blender("addon_cases.bake_material_sun_renders", str(tmp_path), backend)
    assert all(x == ["FINISHED"] for x in r["ops"])
    assert r["scripts"] == 1 and r["drivers"] == 7  # LightVector x3, LightColor x3, Strength
    assert r["record"]["chosen_sine_dg"] == "map" and r["record"]["lamps"] == ["Sun"]
    assert r["record"]["backend"] == backend
    assert r["packed"]
    imgs = []
    for rend in r["renders"]:
        got = _read(rend["path"])
        assert got.std() > 0.01  # not a constant image
        want = _predict(r["map"], rend["light"], 60.0, r["energy"], r["kd"], r["ks"], r["ambient"],
                        r["record"]["bump_correction"])
        rng = np.random.default_rng(1)
        idx = rng.integers(0, 96, size=(300, 2))
        err = np.abs(got[idx[:, 0], idx[:, 1]] - want[idx[:, 0], idx[:, 1]]).max()
        assert err < 2e-3, err
        imgs.append(got)
    # the highlight moves with the sun: the brightest texels are elsewhere
    lum = [im.sum(-1) for im in imgs]
    top = [set(np.argsort(x.ravel())[-50:]) for x in lum]
    assert len(top[0] & top[1]) < 10
    assert np.abs(imgs[0] - imgs[1]).max() > 0.1

    # Self-contained: a fresh process WITHOUT the add-on opens the .blend and renders the same.
    code = f"""
import bpy, sys
assert "perturbed_brdf" not in sys.modules
bpy.ops.wm.open_mainfile(filepath={str(tmp_path / 'scene.blend')!r})
scene = bpy.context.scene
scene.render.filepath = {str(tmp_path / 'farm.exr')!r}
bpy.ops.render.render(write_still=True)
print("FARM-OK", "perturbed_brdf" in sys.modules)
"""
    env = dict(os.environ, PYTHONPATH="")
    p = subprocess.run([sys.executable, "-I", "-c", code], capture_output=True, text=True, timeout=600,
                       cwd=tmp_path, env=env)
    assert "FARM-OK False" in p.stdout, p.stdout[-2000:] + p.stderr[-3000:]
    farm = _read(tmp_path / "farm.exr")
    assert np.abs(farm - imgs[1]).max() < 1e-6


def _bad(code_before: str, call: str, tmp_path) -> dict:
    out = run_bpy(f"OUT = {str(tmp_path)!r}", SETUP, code_before, f"""
        before = (len(bpy.data.materials), len(bpy.data.images), sorted(os.listdir(OUT)),
                  scene.render.engine, len(bpy.data.texts))
        try:
            res = {call}
            msg = ""
        except RuntimeError as e:
            res, msg = None, str(e)
        after = (len(bpy.data.materials), len(bpy.data.images), sorted(os.listdir(OUT)),
                 scene.render.engine, len(bpy.data.texts))
        print(json.dumps({{"res": list(res) if res else None, "msg": msg, "same": before == after,
                          "before": before, "after": after}}))
    """)
    return _last_json(out)


BAD = {
    "no active object": ("bpy.context.view_layer.objects.active = None\n"
                         "bpy.ops.perturbed_brdf.bake_offset_map()\n",
                         "bpy.ops.perturbed_brdf.create_material()", "no active object"),
    "object without UVs": ("bpy.ops.perturbed_brdf.bake_offset_map()\n"
                           "me = bpy.data.meshes.new('q'); me.from_pydata([(0,0,0),(1,0,0),(0,1,0)], [], [(0,1,2)])\n"
                           "ob = bpy.data.objects.new('NoUV', me); scene.collection.objects.link(ob)\n",
                           "bpy.ops.perturbed_brdf.create_material(object_name='NoUV')", "has no UV map"),
    "image with no pixels": ("e = bpy.data.images.new('empty', 8, 8); e.source = 'FILE'; "
                             "e.filepath = '/nonexistent/x.png'; s.image = e\n",
                             "bpy.ops.perturbed_brdf.bake_offset_map()", "has no pixels"),
    "missing file": ("s.source_kind = 'FILE'; s.filepath = '/nonexistent/height.png'\n",
                     "bpy.ops.perturbed_brdf.bake_offset_map()", "not found"),
    "non-Cycles scene": ("bpy.ops.perturbed_brdf.bake_offset_map()\n"
                         "scene.render.engine = runtime.eevee_engine(); s.switch_engine = False; s.backend = 'osl'\n",
                         "bpy.ops.perturbed_brdf.create_material(object_name=plane.name)", "needs Cycles"),
    "read-only output folder": ("s.output_dir = READONLY\n", "bpy.ops.perturbed_brdf.bake_offset_map()",
                                "not writable"),
    "map without tilt for exact": ("s.layout = 'cos'\nbpy.ops.perturbed_brdf.bake_offset_map()\n",
                                   "bpy.ops.perturbed_brdf.create_material(object_name=plane.name)",
                                   "needs the tilt direction"),
    "no lamps": ("bpy.ops.perturbed_brdf.bake_offset_map()\n"
                 "bpy.ops.perturbed_brdf.create_material(object_name=plane.name)\n",
                 "bpy.ops.perturbed_brdf.wire_lights(object_name=plane.name)", "no lamp in the scene"),
    # numbers out of range: refused in one line, not clamped (no hard limit clamps them first)
    "negative bake strength": ("s.strength = -3.0\n", "bpy.ops.perturbed_brdf.bake_offset_map()",
                               "strength -3 is out of range"),
    "exponent 0": ("bpy.ops.perturbed_brdf.bake_offset_map()\ns.exponent = 0.0\n",
                   "bpy.ops.perturbed_brdf.create_material(object_name=plane.name)", "exponent 0 is out of range"),
    "exponent 100000": ("bpy.ops.perturbed_brdf.bake_offset_map()\ns.exponent = 1e5\n",
                        "bpy.ops.perturbed_brdf.create_material(object_name=plane.name)",
                        "exponent 100000 is out of range: it must be from 1 to 10000"),
    "NaN exponent": ("bpy.ops.perturbed_brdf.bake_offset_map()\ns.exponent = float('nan')\n",
                     "bpy.ops.perturbed_brdf.create_material(object_name=plane.name)", "not a finite number"),
    "negative ambient": ("bpy.ops.perturbed_brdf.bake_offset_map()\ns.ambient = -0.2\n",
                         "bpy.ops.perturbed_brdf.create_material(object_name=plane.name)",
                         "ambient -0.2 is out of range: it must be at least 0"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_reports_clearly_and_changes_nothing(case, tmp_path):
    before, call, words = BAD[case]
    if case == "read-only output folder":
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        # root ignores permission bits; /sys refuses new files even to root
        before = f"READONLY = {('/sys' if os.geteuid() == 0 else str(ro))!r}\n" + before
    r = _bad("import os\n" + before, call, tmp_path)
    assert r["res"] is None and words in r["msg"], r
    assert r["same"], r
    assert "Traceback" not in r["msg"]


def test_non_cycles_scene_is_switched_when_allowed(tmp_path):
    out = run_bpy(f"OUT = {str(tmp_path)!r}", SETUP, """
        bpy.ops.perturbed_brdf.bake_offset_map()
        scene.render.engine = runtime.eevee_engine()
        s.backend = "osl"
        r = bpy.ops.perturbed_brdf.create_material(object_name=plane.name)
        print(json.dumps({"r": list(r), "engine": scene.render.engine, "osl": scene.cycles.shading_system}))
    """)
    r = _last_json(out)
    assert r == {"r": ["FINISHED"], "engine": "CYCLES", "osl": True}


def test_auto_sine_is_recorded_for_the_isotropic_method(tmp_path):
    out = run_bpy(f"OUT = {str(tmp_path)!r}", SETUP, """
        s.layout = "cos"
        bpy.ops.perturbed_brdf.bake_offset_map()
        s.method = "isotropic"
        bpy.ops.perturbed_brdf.create_material(object_name=plane.name)
        node = next(n for n in plane.active_material.node_tree.nodes
                    if n.bl_idname in ("ShaderNodeScript", "ShaderNodeGroup"))
        from perturbed_brdf.blender import node_group
        from perturbed_brdf.core import contract
        spec = node_group.spec_of(node.node_tree) if node.bl_idname == "ShaderNodeGroup" else None
        if spec is None:  # the script node (or the generic group): its selector values, as names
            spec = node_group.Spec.from_sockets({k: node.inputs[k].default_value for k in contract.SELECTORS})
        print(json.dumps({"rec": json.loads(plane.active_material["perturbed_brdf"]), "kind": node.bl_idname,
                          "sine_g": spec.sine_g, "sine_dg": spec.sine_dg, "layout": spec.layout}))
    """)
    r = _last_json(out)
    from perturbed_brdf.core import accuracy
    chosen, _ = accuracy.auto_sine(60.0, 0.5 / 255)
    assert r["rec"]["chosen_sine_g"] == chosen and r["rec"]["auto"]["candidates"]
    assert (r["sine_g"], r["sine_dg"], r["layout"]) == (chosen, chosen, "cos"), r


# What Blender's own Python offers an add-on besides the standard library (numpy and
# OpenImageIO are bundled; 4.2 has no OpenImageIO, which core.imageio handles).
BLENDER_MODULES = {"bpy", "bpy_extras", "bmesh", "mathutils", "gpu", "idprop", "addon_utils",
                   "numpy", "OpenImageIO", "cycles", "_cycles"}


def zip_imports_outside_blender(zf) -> list[str]:
    """Every import in the zip's Python files that Blender cannot satisfy: a module neither in
    the standard library nor bundled, or a relative import of a module the zip does not hold
    (``from ..core import x`` needs ``core/x.py`` unless ``core/__init__.py`` defines x)."""
    import ast
    names = set(zf.namelist())

    def is_module(parts):
        return f"{'/'.join(parts)}.py" in names or f"{'/'.join(parts)}/__init__.py" in names

    def defines(parts, name):
        init = f"{'/'.join(parts)}/__init__.py" if parts else "__init__.py"
        tree = ast.parse(zf.read(init).decode("utf-8"))
        return any(getattr(t, "id", None) == name or getattr(t, "name", None) == name for t in ast.walk(tree))

    bad = []
    for n in sorted(x for x in names if x.endswith(".py")):
        here = n.split("/")[:-1]
        for node in ast.walk(ast.parse(zf.read(n).decode("utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level:
                base = here[: len(here) - node.level + 1] + (node.module.split(".") if node.module else [])
                if node.module and not is_module(base):
                    bad.append(f"{n}:{node.lineno}: .{'.'.join(base)} is not in the zip")
                    continue
                package = f"{'/'.join(base)}/__init__.py" in names or not base
                for a in node.names:
                    if package and not is_module(base + [a.name]) and not defines(base, a.name):
                        bad.append(f"{n}:{node.lineno}: .{'.'.join(base + [a.name])} is not in the zip")
            elif isinstance(node, (ast.Import, ast.ImportFrom)):
                for top in ([a.name for a in node.names] if isinstance(node, ast.Import) else [node.module]):
                    root = top.split(".")[0]
                    if root not in sys.stdlib_module_names and root not in BLENDER_MODULES:
                        bad.append(f"{n}:{node.lineno}: {top} is not in Blender")
    return bad


def test_the_zip_import_check_has_power(tmp_path):
    import zipfile
    z = tmp_path / "probe.zip"
    with zipfile.ZipFile(z, "w") as zf:
        zf.writestr("__init__.py", "def register(): pass\n")
        zf.writestr("core/__init__.py", "")
        zf.writestr("core/bake.py", "import numpy, json\nimport flip_evaluator\nfrom . import bake\n")
        zf.writestr("blender/__init__.py", "")
        zf.writestr("blender/x.py", "from ..harness import scene\nfrom ..core import metrics, bake\n"
                                    "from . import y\nfrom .. import register\nfrom ..core.bake import LAYOUTS\n")
    bad = zip_imports_outside_blender(zipfile.ZipFile(z))
    assert bad == ["blender/x.py:1: .harness is not in the zip",
                   "blender/x.py:2: .core.metrics is not in the zip",
                   "blender/x.py:3: .blender.y is not in the zip",
                   "core/bake.py:2: flip_evaluator is not in Blender"], bad


def _readme_build(tmp_path) -> list[str]:
    """The README's build for any platform, run as written in a copy of the repository, with the
    pip module's own extension tool standing in for the blender binary: the zip's file list."""
    import re
    import shutil
    import zipfile
    from perturbed_brdf.jobs import build_extension
    block = re.search(r"```sh\n(mkdir -p addon/perturbed_brdf/osl.*?)```", (ROOT / "README.md").read_text(), re.S)
    assert block, "README.md has no build-anywhere block"
    copy = tmp_path / "clone"
    shutil.copytree(ROOT / "addon", copy / "addon", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    shutil.copytree(ROOT / "osl", copy / "osl")
    for line in block.group(1).strip().splitlines():
        if line.startswith("blender --command extension "):
            args = line.split()[3:]
            cmd = [sys.executable, str(build_extension.blender_ext()), *args]
        else:
            cmd = ["bash", "-c", line]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=copy)
        assert p.returncode == 0, (line, p.stdout + p.stderr)
    zips = list((copy / "dist").glob("perturbed_brdf-*.zip"))
    assert len(zips) == 1
    return sorted(zipfile.ZipFile(zips[0]).namelist())


def test_extension_zip_validates_installs_and_registers(tmp_path):
    p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "build-extension", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stdout + p.stderr
    zips = list(tmp_path.glob("perturbed_brdf-*.zip"))
    assert len(zips) == 1
    import zipfile
    names = zipfile.ZipFile(zips[0]).namelist()
    # the README's way on any platform (blender --command extension build) gives the same zip
    assert _readme_build(tmp_path) == sorted(names)
    assert "blender_manifest.toml" in names and "osl/perturbed_brdf.osl" in names and "osl/pb_sines.h" in names
    assert not any("__pycache__" in n for n in names)
    # What ships is what runs: no scaffolding, and nothing imports outside Blender's own Python.
    assert not any(n.split("/")[0] in ("harness", "jobs", "reports") or n == "cli.py" for n in names), names
    assert "osl/pb_sine_stress.osl" not in names and "osl/pb_contract.h" in names
    outside = zip_imports_outside_blender(zipfile.ZipFile(zips[0]))
    assert not outside, outside
    # Install with Blender's own extension system into a throwaway user folder, enabled.
    user = tmp_path / "user"
    user.mkdir()
    code = f"""
import bpy, sys, json
r = bpy.ops.extensions.package_install_files(filepath={str(zips[0])!r}, repo="user_default",
                                             enable_on_install=True)
name = "bl_ext.user_default.perturbed_brdf"
mod = sys.modules[name]
osl = sys.modules[name + ".core.osl_source"]
bpy.ops.mesh.primitive_plane_add()
made = bpy.ops.perturbed_brdf.create_material.poll() and hasattr(bpy.types.Scene, "perturbed_brdf")
from importlib import import_module
material = import_module(name + ".blender.material")
# every module the zip ships imports inside Blender
shipped = [n[:-3].replace("/", ".").removesuffix(".__init__") for n in {names!r} if n.endswith(".py")]
imported = [import_module(name + ("." + m if m != "__init__" else "")).__name__ for m in shipped]
mat, node = material.osl_material("check")
print(json.dumps({{"install": list(r), "enabled": name in bpy.context.preferences.addons,
                  "file": mod.__file__, "osl": str(osl.shader_dir()), "ok": made,
                  "sockets": len(node.inputs), "imported": len(imported)}}))
"""
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user), PYTHONPATH="")
    p = subprocess.run([sys.executable, "-I", "-c", code], capture_output=True, text=True, timeout=300,
                       env=env, cwd=tmp_path)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    r = json.loads(p.stdout.strip().splitlines()[-1])
    assert r["install"] == ["FINISHED"] and r["enabled"] and r["ok"]
    assert r["file"].startswith(str(user)) and r["osl"].startswith(str(user))
    assert r["sockets"] == 31  # the shader compiled from the installed copy (its 31 inputs)
    assert r["imported"] == sum(n.endswith(".py") for n in names) > 15


@pytest.mark.parametrize("backend", ["osl", "nodes"])
def test_wire_lights_sums_one_node_per_lamp_and_is_idempotent(tmp_path, backend):
    r = call_in_blender("addon_cases.wire_lights_twice_then_one", str(tmp_path), backend)
    assert r["r"] == [["FINISHED"]] * 3
    assert r["kinds"] == ["ShaderNodeScript" if backend == "osl" else "ShaderNodeGroup"] * 3
    # sun + point + spot, two Add Shaders; 7 drivers each (LightVector, LightColor, Strength),
    # the spot 5 more (its axis, cone size and blend)
    assert r["first"] == r["second"] == [3, 2, 26]
    assert r["third"] == [1, 0, 7]
    # the ambient term is added once, whatever the backend (it was once per lamp on nodes)
    assert r["ambients"][:2] == [0.0, 0.0] and r["ambients"][2] > 0, r["ambients"]
    v = r["vals"]
    assert v["type"] == "point" and np.allclose(v["vec"], [0.5, -0.3, 1.2], atol=1e-6)
    assert abs(v["strength"] - 40.0) < 1e-4 and v["ambient"] > 0  # the lamp's power, in W
    assert r["spot"] == [["FINISHED"], "spot", [1, 0, 12]]


def test_auto_backend_picks_nodes_for_eevee_and_gpu_and_osl_for_cpu(tmp_path):
    out = run_bpy(f"OUT = {str(tmp_path)!r}", SETUP, """
        bpy.ops.perturbed_brdf.bake_offset_map()
        got = {}
        for name, engine, device in (("eevee", runtime.eevee_engine(), "CPU"), ("gpu", "CYCLES", "GPU"),
                                     ("cpu", "CYCLES", "CPU")):
            scene.render.engine = engine
            scene.cycles.device = device
            bpy.ops.perturbed_brdf.create_material(object_name=plane.name)
            mat = plane.active_material
            kinds = sorted({n.bl_idname for n in mat.node_tree.nodes if n.bl_idname in ("ShaderNodeScript", "ShaderNodeGroup")})
            rec = json.loads(mat["perturbed_brdf"])
            got[name] = [rec["backend"], kinds, scene.render.engine]
            got[name + "_filtered"] = [rec["filtered"], rec["footprint"]["max_texels_per_pixel"],
                                       rec["neighbours"]["max_deg"]]
        # EEVEE mip-maps: a quarter of the resolution puts four texels in a pixel
        scene.render.engine = runtime.eevee_engine()
        scene.render.resolution_percentage = 25
        bpy.ops.perturbed_brdf.create_material(object_name=plane.name)
        rec = json.loads(plane.active_material["perturbed_brdf"])
        got["eevee_minified"] = [rec["filtered"], rec["footprint"]["max_texels_per_pixel"], rec["filtered_reason"]]
        scene.render.engine = "CYCLES"  # Cycles' Linear reads average four texels: the same answer
        bpy.ops.perturbed_brdf.create_material(object_name=plane.name)
        got["cycles_minified"] = json.loads(plane.active_material["perturbed_brdf"])["filtered"]
        got["eevee_id"] = runtime.eevee_engine()
        print(json.dumps(got))
    """)
    r = _last_json(out)
    assert r["eevee_id"] == ("BLENDER_EEVEE" if BPY_VERSION >= (5, 0) else "BLENDER_EEVEE_NEXT")
    assert r["eevee"] == ["nodes", ["ShaderNodeGroup"], r["eevee_id"]]  # EEVEE stays EEVEE
    assert r["gpu"] == ["nodes", ["ShaderNodeGroup"], "CYCLES"]
    assert r["cpu"] == ["osl", ["ShaderNodeScript"], "CYCLES"]
    # the auto filtered-map choice: one texel a pixel is never minified, so the map's neighbours
    # decide (renormalized where the two most unlike, blended, lose over half an 8-bit level of
    # the n = 60 lobe's peak: 1 - cos(angle / 2)^60); a quarter of the resolution is minified
    for name in ("eevee", "gpu", "cpu"):
        f, rho, worst = r[name + "_filtered"]
        unlike = 1 - np.cos(np.radians(worst) / 2) ** 60 > 0.5 / 255
        assert f == ("renormalize" if unlike else "none") and rho == pytest.approx(1.0, abs=1e-3), (f, worst)
    f, rho, why = r["eevee_minified"]
    assert f == "renormalize" and rho == pytest.approx(4.0, rel=1e-3) and "minified" in why
    assert r["cycles_minified"] == "renormalize"


# Blender 4.2 bundles no OpenImageIO: the add-on's bake must then go through Blender's own
# image datablocks. The same bakes (image and file sources, two layouts) in a process where
# `import OpenImageIO` fails and in one where it works must give the same maps per pixel.
NO_OIIO = 'import sys\nsys.modules["OpenImageIO"] = None  # import OpenImageIO now raises ImportError\n'
BAKE_EACH_WAY = """
from perturbed_brdf.core import imageio
s.pack_map = False
got = {"oiio": imageio.has_openimageio()}
for kind in ("IMAGE", "FILE"):
    s.source_kind, s.filepath = kind, HEIGHT_FILE
    for layout in ("cos", "cos_sin_tilt"):
        s.layout = layout
        r = bpy.ops.perturbed_brdf.bake_offset_map()
        got[f"{kind}/{layout}"] = [list(r), bpy.path.abspath(s.map_image.filepath), bpy.path.abspath(s.normal_image.filepath),
                                   s.map_image.get("perturbed_brdf_layout")]
s.format = "png16"
try:
    got["png16"] = list(bpy.ops.perturbed_brdf.bake_offset_map())
except RuntimeError as e:
    got["png16"] = str(e)
print(json.dumps(got))
"""


def test_bake_without_openimageio_goes_through_blenders_images_with_the_same_result(tmp_path):
    height = tmp_path / "height.png"
    rng = np.random.default_rng(3)
    imageio.write_image(height, rng.random((40, 56, 1)).astype(np.float32), "png16")
    res = {}
    for name, before in (("oiio", ""), ("blender", NO_OIIO)):
        out = tmp_path / name
        out.mkdir()
        res[name] = _last_json(run_bpy(f"OUT = {str(out)!r}; HEIGHT_FILE = {str(height)!r}", SETUP, BAKE_EACH_WAY,
                                       before=before))
    assert res["oiio"]["oiio"] is True and res["blender"]["oiio"] is False
    for key in ("IMAGE/cos", "IMAGE/cos_sin_tilt", "FILE/cos", "FILE/cos_sin_tilt"):
        a, b = res["oiio"][key], res["blender"][key]
        assert a[0] == b[0] == ["FINISHED"] and a[3] == b[3] == key.split("/")[1], (a, b)
        for i in (1, 2):  # the offset map, then the normal map beside it
            want, info = imageio.read_image(a[i])
            got, _ = imageio.read_image(b[i])
            assert got.shape[:2] == want.shape[:2] and got.shape[2] >= info.nchannels
            assert np.abs(got[..., :info.nchannels] - want).max() < 1e-6, (key, i)
            assert np.ptp(want) > 0.05  # a real map, not a flat one
    # what Blender's images cannot write is refused in one line, and nothing is written
    assert "needs OpenImageIO" in res["blender"]["png16"] and "Traceback" not in res["blender"]["png16"]
    assert res["oiio"]["png16"] == ["FINISHED"]
    assert not [p for p in (tmp_path / "blender").iterdir() if ".png" in p.name]  # temporaries included


@pytest.mark.parametrize("backend", ["osl", "nodes"])
def test_create_material_again_keeps_the_lamps_wired(tmp_path, backend):
    # issue 13, defect 3: a rebuild used to replace the wired material with an unwired one lit
    # by the shader's built-in default light (mean brightness 0.75 -> 0.47)
    r = call_in_blender("addon_cases.rebuild_keeps_the_lamps", str(tmp_path), backend)
    assert r["r"] == [["FINISHED"], ["FINISHED"]]
    assert r["lamps"] == ["Point", "Sun"] and r["lamp_nodes"] == 2
    assert r["types"] == [["Point", "point"], ["Sun", "sun"]]  # each lamp's node evaluates its own type
    assert abs(r["after"] - r["before"]) < 1e-6 * max(1.0, r["before"]) and r["before"] > 0.05
    assert r["lamps_after_delete"] == ["Sun"]  # the deleted lamp is not wired again


def test_two_uv_maps_and_a_renamed_map_follow_the_map_blender_renders_with(tmp_path):
    # issue 13, defects 4 and 5: the material read the *active* UV map by name while the node
    # group's bitangent came from the render map (nodes-classic RMSE 0.124), and renaming the
    # map broke it silently (mean 0.75 -> 1.00)
    r = call_in_blender("addon_cases.two_uv_maps_and_a_rename", str(tmp_path))
    assert r["uv_map"] == "UVMap" and r["mean"] > 0.05
    assert r["nodes_vs_reference"] < 2e-3, r
    assert r["osl_vs_reference"] < 2e-3, r
    assert r["renamed_vs_nodes"] < 1e-6, r


def test_an_srgb_image_datablock_bakes_as_its_file_data(tmp_path):
    # issue 13, defect 8: a 16-bit height PNG as a datablock in sRGB (Blender's default) baked
    # to another map than the same file (max delta cos 0.216): its float buffer is linearized
    height = tmp_path / "height16.png"
    y, x = (np.mgrid[0:64, 0:80] + 0.5) / 64
    imageio.write_image(height, (0.5 + 0.4 * np.sin(7 * x) * np.cos(5 * y))[..., None].astype(np.float32), "png16")
    r = call_in_blender("addon_cases.srgb_datablock_bakes_as_its_file", str(tmp_path), str(height))
    assert r["colorspace"] == "sRGB" and r["is_float"]  # the case that linearizes (and is left as it was)
    assert r["image_vs_file"] == 0.0 and r["packed_vs_file"] == 0.0, r


def test_unpacked_maps_on_osl_are_warned_in_the_report_and_the_panel(tmp_path):
    # OpenImageIO mip-maps file images in OSL: the render is filtered (RMSE 0.08 off the Normal
    # Map node reference on the plane); nothing said so before
    out = run_bpy(f"OUT = {str(tmp_path)!r}", SETUP, """
        from perturbed_brdf.blender import material
        s.pack_map = False
        bpy.ops.perturbed_brdf.bake_offset_map()
        got = {}
        for backend in ("osl", "nodes"):
            s.backend = backend
            print(f"CASE {backend}", flush=True)
            r = bpy.ops.perturbed_brdf.create_material(object_name=plane.name)
            got[backend] = [list(r), material.unpacked_warning(backend, (s.map_image,))]
        s.map_image.pack()
        got["packed"] = material.unpacked_warning("osl", (s.map_image,))
        print(json.dumps(got))
    """)
    r = _last_json(out)
    assert r["osl"][0] == ["FINISHED"] and r["nodes"][0] == ["FINISHED"]
    assert "OSL backend: OpenImageIO mip-maps file images" in r["osl"][1] and r["nodes"][1] == "" and r["packed"] == ""
    osl_part = out.split("CASE osl")[1].split("CASE nodes")[0]
    nodes_part = out.split("CASE nodes")[1].split("{")[0]  # its reports, before the JSON
    assert "Warning: unpacked map(s)" in osl_part and "unpacked map" not in nodes_part


def test_create_material_keeps_the_material_it_replaces_in_the_file(tmp_path):
    # issue 20, step 0: Create Material left the artist's material with no user, so saving the
    # file deleted it for good (saved, reopened: gone)
    r = call_in_blender("addon_cases.create_material_keeps_the_replaced_material", str(tmp_path))
    assert r["r"] == [["FINISHED"], ["FINISHED"]] and r["users_before"] == 1
    assert r["found"], "the artist's material was dropped when the file was saved"
    assert r["roughness"] == pytest.approx(0.321) and r["base_linked"]  # untouched
    assert r["original"] == "Artist" and r["slot"] != "Artist"  # ours stands in and names it
    assert len(r["ours"]) == 1  # the rebuild replaced our earlier build, not piled up beside it
    # Use Original switches Create Material's build back, Use Perturbed returns it to its object only
    assert r["back"] == [["FINISHED"], "Artist"]
    assert r["again"] == [["FINISHED"], r["slot"], "Artist"]


def test_a_bake_from_a_normal_map_sets_it_as_the_classic_image_and_names_it(tmp_path):
    # issue 20: after baking from a normal map, Method = classic said "no normal map: bake one
    # first"; and the bake's warning named a temporary file (".../pb_bake_.../Image_4.exr: 25
    # texels are not normals") instead of the image the user chose
    out = run_bpy(f"""
        import json
        from inside_blender import addon_cases
        print("CALL-RESULT " + json.dumps(addon_cases.bake_from_a_normal_map({str(tmp_path)!r})), flush=True)
    """)
    r = json.loads(next(x for x in out.splitlines() if x.startswith("CALL-RESULT "))[len("CALL-RESULT "):])
    for case in ("data", "srgb", "directx"):
        assert r[case]["r"] == [["FINISHED"], ["FINISHED"]], (case, out[-3000:])
    assert r["data"]["normal_image"] == r["data"]["source"]  # an OpenGL data map serves as it is
    for case in ("srgb", "directx"):  # ... one Blender reads as colour, or DirectX, is converted
        assert r[case]["normal_image"] not in (None, r[case]["source"]), r[case]
    cases = out.split("CASE ")[1:]
    assert len(cases) == 3
    for text in cases:
        name = text.split()[0]
        warned = [x for x in text.splitlines() if "not normals" in x]
        assert len(warned) == 1 and f"image 'normals_{name}'" in warned[0], text[:2000]
        assert "pb_bake_" not in text


def test_the_lamp_handler_reads_drivers_only_when_a_wiring_can_have_changed(tmp_path):
    # issue 20: with 10 000 objects and 30 wired materials every depsgraph update (each step of
    # a drag) cost 61-87 ms in the handler, which read every material's drivers and asked every
    # lamp for users_scene; scripts/bench_lamp_handler.py measures it (README)
    r = call_in_blender("addon_cases.handler_reads_only_what_changed", str(tmp_path))
    for step in ("drag a mesh", "drag a lamp", "lamp power", "material edit"):
        assert r[step]["reads"] == 0, (step, r)
        assert r[step]["lamps"] == ["Sun", "Point"] and r[step]["types"] == ["SUN", "POINT"]
    assert r["lamp type"]["reads"] >= 3 and r["lamp type"]["types"] == ["SUN", "SPOT"]
    assert r["rename"]["lamps"] == ["Sun", "Renamed"]
    assert r["delete"]["lamps"] == ["Renamed"]


def test_frozen_drivers_render_the_same_and_follow_nothing(tmp_path):
    """What a counted render does to a wired material (``wiring.freeze_drivers``): every driver
    replaced by its value renders the same image to the last bit; and it no longer follows the
    lamp (a driven one does: test_bake_material_sun_render_matches_the_core_and_follows_the_sun)."""
    r = call_in_blender("addon_cases.frozen_drivers_render_the_same", str(tmp_path))
    assert r["drivers_before"] == 7 and r["frozen"] == 7 and r["drivers_after"] == 0, r
    driven, frozen, turned = (_read(p) for p in r["paths"])
    assert np.array_equal(driven, frozen)
    assert np.array_equal(frozen, turned)  # the frozen material ignores the sun's new direction
    assert np.abs(driven).max() > 0.05  # lit: an all-black pair would be equal too
