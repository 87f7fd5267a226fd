"""``compare --scene-file``: a user's scene compared and tuned (the example scene of
``examples/scene_file.py``: a Khronos model, a normal-mapped floor, a backdrop with a Bump node).

Independent references: the pixel-to-material attribution against ray casting through every
pixel centre (``inside_blender/scene_file_cases.py``) with scipy's erosion; the metrics
recomputed here from the saved renders; the tuned file reopened and rendered again; the
unconverted material's node tree read from the input and from the tuned file.
"""
import hashlib
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy import ndimage

from conftest import NEWEST, ROOT, call_in_blender, run_bpy
from perturbed_brdf.core import imageio
from perturbed_brdf.harness import tune

SIZE = (128, 96)
#: One timed pair a variant (--repeats 1): the choices here are made by the error budget (with
#: two, the timed phase was 17 s of a run's 27 s, alone).
ARGS = ["--quick", "--methods", "isotropic", "--sines", "exact", "cubic", "--resolution", *map(str, SIZE),
        "--repeats", "1"]


def _compare(path, out, *extra):
    p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "compare", "--scene-file", str(path),
                        "--out", str(out), *ARGS, *extra], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    return json.loads((out / "results.json").read_text()), p


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("scene_file")
    blend, glb = d / "scene.blend", d / "scene.glb"
    run_bpy("from inside_blender import scene_file_cases", f"scene_file_cases.build({str(blend)!r}, {str(glb)!r})",
            "runtime.leave_after_gltf_export()")  # Blender 4.2 would crash at exit after the export
    digest = hashlib.sha256(blend.read_bytes()).hexdigest()
    r, p = _compare(blend, d / "report", "--tune")  # the default budget: display-referred
    return {"dir": d, "blend": blend, "glb": glb, "digest": digest, "report": r, "out": d / "report", "stderr": p.stderr}


def _read(path):
    return imageio.read_image(path)[0][..., :3].astype(np.float64)


def _render(out, r, name):
    x = r["scenes"][0]["exponents"][0]
    return _read(out / (x["reference"] if name == "classic" else
                        next(v for v in x["variants"] if v["name"] == name))["render"])


def test_the_report_says_what_was_converted_left_and_approximated(scene):
    r, out = scene["report"], scene["out"]
    f = r["scene_file"]
    assert f["name"] == "scene.blend" and f["sha256"] == scene["digest"]
    assert hashlib.sha256(scene["blend"].read_bytes()).hexdigest() == scene["digest"]  # the input is untouched
    assert sorted(f["converted"]) == ["Floor", "Material"]
    assert list(f["left"]) == ["Backdrop"] and "Bump node" in f["left"]["Backdrop"]
    lamps = {lamp["name"]: lamp for lamp in f["lamps"]}
    assert set(lamps) == {"Sun", "Point"}
    assert any("angle 1 degrees" in a for a in lamps["Sun"]["approximations"])
    assert any("soft radius 0.1 m" in a for a in lamps["Point"]["approximations"])
    md = (out / "report.md").read_text()
    assert "Backdrop | no |" in md and "Bump node" in md and "scene.blend" in md and scene["digest"] in md
    assert "ETA" in scene["stderr"]  # the progress line
    for name in ("report.html", "speed_vs_error.png", "images/tuned.png"):
        assert (out / name).stat().st_size > 0
    names = [v["name"] for v in r["scenes"][0]["exponents"][0]["variants"]]
    assert names == ["native", "isotropic/exact", "isotropic/cubic"]


def _masks(rc_ids, rc_names, wanted):
    """Each material's interior pixels from the ray-cast numbers: scipy's 3x3 erosion, the
    image border counted as outside."""
    return {n: ndimage.binary_erosion(rc_ids == rc_names.index(n) + 1, structure=np.ones((3, 3)), border_value=0)
            for n in wanted}


def test_per_material_errors_match_masks_from_ray_casting(scene):
    r, d = scene["report"], scene["dir"]
    rc_names = call_in_blender("scene_file_cases.ray_cast_ids", str(scene["blend"]), *SIZE, str(d / "rc.npy"))
    rc = np.load(d / "rc.npy")
    f = r["scene_file"]
    # the flat-colour render and the ray casts agree at the pixel centres (silhouettes may
    # differ by a hair where a ray grazes an edge)
    ids = np.rint(imageio.read_image(f["material_ids"])[0][..., 0]).astype(int)
    names = {int(k): n for k, n in f["material_names"].items()}
    ours = np.vectorize(lambda k: names.get(k, ""))(ids)
    theirs = np.vectorize(lambda k: rc_names[k - 1] if k else "")(rc)
    assert np.mean(ours != theirs) < 0.005
    masks = _masks(rc, rc_names, f["converted"])
    ref = _render(scene["out"], r, "classic")
    spread = []
    for v, rows in r["per_material"].items():
        img = _render(scene["out"], r, v)
        for m, row in rows.items():
            mask = masks[m]
            assert abs(row["pixels"] - mask.sum()) <= 0.01 * mask.sum() + 2
            err = math.sqrt(np.mean((img[mask] - ref[mask]) ** 2))
            psnr = 20 * math.log10(1 / err) if err else None
            if psnr is None or row["psnr_db"] is None:
                assert psnr == row["psnr_db"]
            else:
                assert abs(psnr - row["psnr_db"]) < 0.3, (v, m, psnr, row["psnr_db"])
        spread.append(abs((rows["Floor"]["psnr_db"] or 99) - (rows["Material"]["psnr_db"] or 99)))
    # the power: the materials' errors differ enough that a swapped attribution would fail
    assert max(spread) > 3.0


def _levels(path):
    """An 8-bit PNG's levels (rows, cols, 3) as ints, read here with OpenImageIO."""
    return np.rint(imageio.read_image(path)[0][..., :3] * 255).astype(int)


def test_display_errors_are_of_the_image_the_file_shows(scene):
    """The display budget's numbers: each row's display image is its linear render through the
    file's own view (the example's AgX), as Blender saves it by another path (the EXR loaded as
    an image); each material's p99 and share over one level recomputed from the saved images
    on masks made with scipy's erosion."""
    r, out, d = scene["report"], scene["out"], scene["dir"]
    x = r["scenes"][0]["exponents"][0]
    f = r["scene_file"]
    assert f["prepared"]["view"]["view_transform"] == "AgX" and r["settings"]["budget_space"] == "display"
    shown = {}
    for row in [x["reference"], *x["variants"]]:
        exr = out / row["render"]
        shown[row["name"]] = _levels(exr.with_suffix(".display.png"))
    exr = out / x["reference"]["render"]
    got = call_in_blender("scene_file_cases.display_of", str(scene["blend"]), str(exr), str(d / "agx.png"))
    assert got["view_transform"] == "AgX"
    assert np.abs(shown["classic"] - _levels(d / "agx.png")).max() <= 1
    # the power: AgX is not the Standard view the linear metrics assume
    lin = _read(exr)
    standard = np.round(255 * np.where(np.clip(lin, 0, 1) <= 0.0031308, 12.92 * np.clip(lin, 0, 1),
                                       1.055 * np.clip(lin, 0, 1) ** (1 / 2.4) - 0.055))
    assert np.abs(shown["classic"] - standard).max() > 20
    ids = np.rint(imageio.read_image(f["material_ids"])[0][..., 0]).astype(int)
    names = {n: int(k) for k, n in f["material_names"].items()}
    for v, rows in r["per_material"].items():
        off = np.abs(shown[v] - shown["classic"]).max(axis=-1)
        for m, row in rows.items():
            mask = ndimage.binary_erosion(ids == names[m], structure=np.ones((3, 3)), border_value=0)
            lv = np.sort(off[mask])
            assert row["display"]["levels_p99"] == lv[math.ceil(0.99 * (len(lv) - 1))], (v, m)
            assert row["display"]["levels_max"] == lv[-1]
            assert row["display"]["share_over_1_level"] == pytest.approx(np.mean(lv > 1), abs=1e-12)


def test_the_tuned_file_reopened_gives_the_recorded_error(scene):
    r, d, out = scene["report"], scene["dir"], scene["out"]
    t = r["tuned"]
    assert t["status"] == "ok" and t["budget"] == tune.DEFAULT_BUDGET_LEVELS and t["budget_space"] == "display"
    rows = {v["name"]: v for v in r["scenes"][0]["exponents"][0]["variants"]}
    # the choice follows the rule, recomputed from the report's own rows
    clock = r["timing"]["primary_clock"]
    expect = tune.choose({n: r["per_material"][n] for n in ("isotropic/exact", "isotropic/cubic")},
                         {n: (rows[n].get("timing") or {}).get(f"per_sample_{clock}") for n in rows},
                         tune.DEFAULT_BUDGET_LEVELS, list(rows), space="display")
    assert {m: c["variant"] for m, c in t["choice"].items()} == {m: c["variant"] for m, c in expect.items()}
    tuned = out / "tuned.blend"
    assert tuned.is_file() and tuned != scene["blend"]
    again = call_in_blender("scene_file_cases.rerender", str(tuned), str(d / "again.exr"),
                            r["scene_file"]["prepared"])
    want = {f"{m} [{c['variant']}]" if c["variant"] else m for m, c in t["choice"].items()} | {"Backdrop"}
    assert set(again["slots"]) == want
    img, ref = _read(d / "again.exr"), _render(out, r, "classic")
    err = math.sqrt(np.mean((img - ref) ** 2))
    recorded = t["against_classic"]["psnr_db"]
    if recorded is None:
        assert err == 0.0
    else:
        assert abs(20 * math.log10(1 / err) - recorded) < 0.05
    assert np.max(np.abs(img - _read(out / "renders" / "file" / "tuned.exr"))) < 1e-4


def test_the_tuned_file_keeps_the_scene_as_the_input_had_it(scene):
    before = call_in_blender("scene_file_cases.render_settings", str(scene["blend"]))
    after = call_in_blender("scene_file_cases.render_settings", str(scene["out"] / "tuned.blend"))
    assert before["samples"] == 128 and before["size"][:2] == [640, 480]  # the example's, not the comparison's
    assert before == after


def test_the_unconvertible_material_is_kept_as_it_was(scene):
    before = call_in_blender("scene_file_cases.material_state", str(scene["blend"]), "Backdrop")
    after = call_in_blender("scene_file_cases.material_state", str(scene["out"] / "tuned.blend"), "Backdrop")
    assert json.loads(before)["nodes"] and before == after


def test_bad_scene_file_arguments_are_refused_in_one_line(tmp_path, scene):
    def refused(*args):
        p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "compare", "--out", str(tmp_path / "o"),
                            *args], capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
        return p.stderr
    assert "not a scene file" in refused("--scene-file", str(ROOT / "README.md"))
    assert "not found" in refused("--scene-file", str(tmp_path / "none.blend"))
    assert "PSNR in dB" in refused("--scene-file", str(scene["blend"]), "--budget-space", "linear", "--budget", "0.002")
    assert "8-bit levels" in refused("--scene-file", str(scene["blend"]), "--budget", "-1")
    assert "needs --scene-file" in refused("--budget-space", "display")
    assert "does not apply" in refused("--scene-file", str(scene["blend"]), "--exponents", "50")
    assert "shadows as saved" in refused("--scene-file", str(scene["blend"]), "--engine", "eevee", "--no-shadows")
    assert "needs --scene-file" in refused("--tune")
    own = tmp_path / "own"
    own.mkdir()
    (own / "tuned.blend").write_bytes(scene["blend"].read_bytes())
    assert "written over it" in refused("--scene-file", str(own / "tuned.blend"), "--out", str(own))
    assert "no camera named" in refused("--scene-file", str(scene["blend"]), "--camera", "Nope")
    plain = tmp_path / "plain.blend"
    call_in_blender("scene_file_cases.build_unconvertible", str(plain))
    msg = refused("--scene-file", str(plain), "--quick")
    assert "no material can be converted" in msg and "'Plain'" in msg and "Diffuse BSDF" in msg


@pytest.mark.skipif(not NEWEST, reason="version-independent and slow: the newest Blender only")
def test_a_glb_and_a_blend_of_one_scene_give_the_same_rows(scene, tmp_path):
    a = scene["report"]
    b, _ = _compare(scene["glb"], tmp_path / "glb", "--no-timing")  # rows and errors: no times compared
    fa, fb = a["scene_file"], b["scene_file"]
    assert sorted(fa["converted"]) == sorted(fb["converted"]) and sorted(fa["left"]) == sorted(fb["left"])
    va = {v["name"]: v for v in a["scenes"][0]["exponents"][0]["variants"]}
    vb = {v["name"]: v for v in b["scenes"][0]["exponents"][0]["variants"]}
    assert list(va) == list(vb)
    assert {v: sorted(m) for v, m in a["per_material"].items()} == {v: sorted(m) for v, m in b["per_material"].items()}
    for m in fa["converted"]:
        assert abs(fa["material_pixels"][m] - fb["material_pixels"][m]) <= 0.05 * fa["material_pixels"][m]
    for name in ("isotropic/exact", "isotropic/cubic"):
        for m in fa["converted"]:
            pa, pb = a["per_material"][name][m]["psnr_db"], b["per_material"][name][m]["psnr_db"]
            assert abs((pa or 99) - (pb or 99)) < 0.5, (name, m, pa, pb)  # measured: within 0.1 dB


def test_the_tune_rule_cheapest_within_the_budget_classic_otherwise():
    def iv(ratio, half=0.03):  # an interval as the protocol gives it (95 %, pooled over 20 df)
        return {"ratio": ratio, "low": ratio * math.exp(-half), "high": ratio * math.exp(half),
                "half_width_rel": half, "pooled_df": 20}
    per = {"a": {"M": {"pixels": 10, "psnr_db": 50.0}, "N": {"pixels": 10, "psnr_db": 20.0},
                 "Hidden": {"pixels": 0}},
           "b": {"M": {"pixels": 10, "psnr_db": 41.0}, "N": {"pixels": 10, "psnr_db": None},
                 "Hidden": {"pixels": 0}}}
    got = tune.choose(per, {"a": iv(0.95), "b": iv(0.80)}, 40.0, ["classic", "a", "b"])
    assert got["M"]["variant"] == "b"  # both within 40 dB: the cheaper beyond doubt
    assert got["N"]["variant"] == "b"  # identical (None) is within any budget
    assert got["Hidden"]["variant"] == "b" and "no pixel" in got["Hidden"]["why"]
    got = tune.choose(per, {"a": iv(0.80), "b": iv(1.10)}, 40.0, ["classic", "a", "b"])
    assert got["M"]["variant"] == "a" and got["N"]["variant"] == "classic"  # b is slower than classic
    got = tune.choose(per, {"a": iv(0.95, 0.08), "b": iv(0.93, 0.08)}, 40.0, ["classic", "a", "b"])
    assert got["M"]["variant"] == "classic" and got["M"]["rule"].startswith("tie")  # within the intervals
    got = tune.choose(per, {"a": None, "b": None}, 60.0, ["classic", "a", "b"])
    assert got["M"]["variant"] == "classic" and "no variant within 60 dB" in got["M"]["why"]


def test_a_display_budget_judges_the_image_a_person_sees():
    """A glossy highlight far above 1 sinks the linear PSNR though the display clips it: the
    display budget takes the variant there and the linear one keeps classic; a variant more
    levels off than the budget at the 99th percentile is out; a row without display images is
    never within a display budget."""
    iv = {"ratio": 0.8, "low": 0.76, "high": 0.84, "half_width_rel": 0.05, "pooled_df": 20}
    per = {"a": {"Gloss": {"pixels": 100, "psnr_db": 6.5, "display": {"levels_p99": 1}},
                 "Dull": {"pixels": 100, "psnr_db": 45.0, "display": {"levels_p99": 3}},
                 "Unseen": {"pixels": 100, "psnr_db": 45.0}}}
    shown = tune.choose(per, {"a": iv}, 2.0, ["classic", "a"], space="display")
    assert {m: c["variant"] for m, c in shown.items()} == {"Gloss": "a", "Dull": "classic", "Unseen": "classic"}
    assert shown["Gloss"]["levels_p99"] == 1 and "8-bit levels" in shown["Dull"]["why"]
    linear = tune.choose(per, {"a": iv}, 40.0, ["classic", "a"], space="linear")
    assert {m: c["variant"] for m, c in linear.items()} == {"Gloss": "classic", "Dull": "a", "Unseen": "a"}
    assert "40 dB" in linear["Gloss"]["why"]


def test_display_errors_count_levels_as_a_person_sees_them():
    from perturbed_brdf.harness import metrics
    ref = np.zeros((10, 10, 3), np.uint8)
    img = ref.copy()
    img[0, 0] = (0, 7, 2)  # the largest channel counts: 7 levels
    img[0, 1, 2] = 3
    img[0, 2, 0] = 1  # one level: not "more than one"
    lv = metrics.levels_off(ref, img)
    assert lv[0, 0] == 7 and lv[0, 1] == 3 and lv[0, 2] == 1 and lv.sum() == 11
    e = metrics.display_errors(lv)
    # 100 pixels: the 99th percentile falls at 98.01 of the sorted indices 0..99, rounded up: the 7
    assert e == {"levels_p99": 7, "levels_max": 7, "share_over_1_level": 0.02}
    assert metrics.display_errors(lv[1:]) == {"levels_p99": 0, "levels_max": 0, "share_over_1_level": 0.0}


@pytest.mark.skipif(not NEWEST, reason="the tie rule, the intervals and the batch's timed path are version-independent "
                                       "(one tuned run per Blender above): the newest Blender only")
def test_a_second_tuned_run_as_a_timed_batch_task_holds_the_machine_and_gives_the_same_choices(scene, tmp_path):
    """Answers that hold: the same command run again, as ``batch compare``'s task, chooses the same
    variant per material (the timings differ from run to run; the choice is made by intervals, ties
    to classic). A timed compare holds the machine (a cluster of one single-threaded worker), and
    the library's report gives the tuned choice."""
    out = tmp_path / "batch"
    p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "batch", "compare", str(scene["blend"]), "--out",
                        str(out), "--quiet", "--job-args=" + " ".join([*ARGS, "--tune"])],
                       capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-4000:]
    assert "a LocalCluster of 1 single-threaded worker" in p.stderr  # a timed compare: one at a time
    again = json.loads((out / "scene" / "results.json").read_text())
    first = {m: c["variant"] for m, c in scene["report"]["tuned"]["choice"].items()}
    assert {m: c["variant"] for m, c in again["tuned"]["choice"].items()} == first
    assert all(c.get("rule") for c in again["tuned"]["choice"].values())
    record = json.loads(call_in_blender("scene_file_cases.tuned_record", str(out / "scene" / "tuned.blend")))
    assert {m: r["variant"] for m, r in record.items()} == first and all(r["rule"] for r in record.values())
    row = next(r for r in json.loads((out / "report.json").read_text())["rows"] if r["name"] == "scene.blend")
    assert row["detail"]["choice"] == again["tuned"]["choice"] and row["detail"]["timed"]
    md = (out / "report.md").read_text()
    for mat, c in again["tuned"]["choice"].items():
        assert f"| scene.blend | {mat} | {c['variant']} (tuned) | {c['ratio']:.3g}" in md
