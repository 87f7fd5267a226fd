"""The comparison report (quick): structure, numbers consistent with the saved images, the
auto choice and the Pareto front marked, and the page in a real headless browser."""
import json
import math
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import BPY_VERSION_STR, ROOT
from perturbed_brdf.core import accuracy, imageio, scenes


def srgb8(linear):
    """8-bit sRGB display values, written out independently of core.metrics."""
    x = np.clip(linear.astype(np.float64), 0, 1)
    v = np.where(x <= 0.0031308, x * 12.92, 1.055 * x ** (1 / 2.4) - 0.055)
    return np.round(v * 255)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "compare", "--out", str(out), "--quick"],
                       capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    return out, json.loads((out / "results.json").read_text())


def test_report_files_and_structure(report):
    out, r = report
    for f in ("report.html", "report.md", "results.json", "speed_vs_error.png"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0
    assert [s["name"] for s in r["scenes"]] == list(scenes.SCENES)
    assert r["settings"]["quick"] and r["machine"]["cpu"] and r["versions"]["bpy"] == BPY_VERSION_STR
    for s in r["scenes"]:
        for x in s["exponents"]:
            assert x["reference"]["status"] == "ok" and x["reference"]["median_s"] > 0
            names = [v["name"] for v in x["variants"]]
            assert "native" in names and "exact/map" in names and "isotropic/heron2" in names
            for v in x["variants"]:
                assert v["status"] == "ok", v
                assert len(v["times_s"]) == r["settings"]["repeats"]
                assert abs(v["ratio_to_reference"] - v["median_s"] / x["reference"]["median_s"]) < 1e-9
                assert (out / v["image"]).is_file() and (out / v["diff_image"]).is_file()


def test_metrics_recomputed_from_the_saved_renders_match(report):
    out, r = report
    for s in r["scenes"]:
        x = s["exponents"][0]
        ref = imageio.read_image(out / "renders" / s["name"] / f"{x['exponent']:g}__classic.exr")[0][..., :3]
        for v in x["variants"]:
            img = imageio.read_image(out / "renders" / s["name"] / f"{x['exponent']:g}__{v['name'].replace('/', '__')}.exr")[0][..., :3]
            d = img.astype(np.float64) - ref
            rmse = math.sqrt(float(np.mean(d * d)))
            assert abs(rmse - v["rmse"]) <= 1e-9 * max(1, rmse)
            psnr = None if rmse == 0 else 20 * math.log10(1 / rmse)
            assert (psnr is None and v["psnr_db"] is None) or abs(psnr - v["psnr_db"]) < 1e-9
            assert abs(np.abs(d).max() - v["max_abs"]) < 1e-12
            share = np.mean(np.any(srgb8(img) != srgb8(ref), -1))
            assert abs(share - v["share_8bit_differs"]) < 1e-12
        # the paper's isotropic method is visibly different on relief this strong, and the exact
        # method is closer to the reference than any isotropic variant (it equals classic per
        # texel; what remains is texture filtering, which averages different quantities)
        iso = [v for v in x["variants"] if v["method"] == "isotropic"]
        assert min(v["share_8bit_differs"] for v in iso) > 0.0
        exact = next(v for v in x["variants"] if v["name"] == "exact/map")
        assert exact["rmse"] < min(v["rmse"] for v in iso)


def test_pareto_auto_and_cheapest_identical_are_consistent(report):
    _, r = report
    for s in r["scenes"]:
        for x in s["exponents"]:
            cand = [v for v in x["variants"] if v["role"] == "variant"]
            front = accuracy.pareto_front([(v["ratio_to_reference"], v["rmse"]) for v in cand])
            assert [bool(v.get("pareto")) for v in cand] == front
            assert set(x["auto"]) == {"isotropic", "signed", "exact"} and x["auto"]["exact"] == "exact/map"
            for m, n in x["auto"].items():
                assert next(v for v in cand if v["name"] == n)["auto"]
            ident = [v for v in cand if v["share_8bit_differs"] == 0]
            if ident:
                assert x["cheapest_identical"] == min(ident, key=lambda v: v["ratio_to_reference"])["name"]
            else:
                assert x["cheapest_identical"] is None


def test_page_loads_in_headless_chromium_with_every_image(report, tmp_path):
    out, _ = report
    shot = tmp_path / "page.png"
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "check_report_page.py"), str(out / "report.html"),
                        "--screenshot", str(shot)], capture_output=True, text=True, timeout=400)
    assert p.returncode == 0, p.stdout + p.stderr
    assert shot.stat().st_size > 10_000


def test_user_map_adds_a_scene_and_bad_arguments_are_refused(tmp_path):
    h = tmp_path / "h.png"
    y, x = np.mgrid[0:64, 0:64] / 64
    imageio.write_image(h, (0.5 + 0.4 * np.sin(12 * x) * np.sin(9 * y)).astype(np.float32), fmt="png16")
    cmd = [sys.executable, "-m", "perturbed_brdf.cli", "compare", "--quick", "--scene", "disk", "--methods", "exact",
           "--sines", "exact", "--out", str(tmp_path / "r")]
    p = subprocess.run(cmd + ["--height", str(h)], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    r = json.loads((tmp_path / "r" / "results.json").read_text())
    assert [s["name"] for s in r["scenes"]] == ["disk", "user"]
    user = r["scenes"][1]["exponents"][0]
    assert all(v["status"] == "ok" for v in user["variants"]) and user["reference"]["status"] == "ok"
    for extra, words in ((["--height", str(tmp_path / "missing.png")], "not found"),
                         (["--height", str(h), "--normal", str(h)], "not both"),
                         (["--repeats", "0"], "at least 1")):
        p = subprocess.run(cmd + extra, capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert p.returncode == 2 and words in p.stderr, p.stderr


def test_a_failed_variant_and_a_crashed_worker_are_results_not_the_end(tmp_path):
    from perturbed_brdf.jobs import compare
    from perturbed_brdf.reports import compare_report
    variants = [v for v in compare.plan(["exact"], ["exact"]) if v["name"] in ("classic", "exact/map")]
    variants.append({"name": "bogus/exact", "method": "bogus", "sine_g": "exact", "sine_dg": "exact", "role": "variant"})
    base = {"scene": "disk", "exponents": [20.0], "variants": variants, "resolution": [48, 36], "samples": 1,
            "threads": 1, "repeats": 1, "map_size": 64, "user_map": None}
    results = {}
    for mode in ("quality", "timing"):
        (tmp_path / mode).mkdir()
        task = dict(base, mode=mode, out=str(tmp_path / "renders"), work=str(tmp_path / "work"),
                    result=str(tmp_path / mode / "r.json"))
        (tmp_path / "renders").mkdir(exist_ok=True)
        results[mode] = compare._worker(task, compare.Progress(3, mode))
    q = results["quality"]
    assert q["20/classic"]["status"] == "ok" and q["20/exact/map"]["status"] == "ok"
    assert q["20/bogus/exact"]["status"] == "error" and "bogus" in q["20/bogus/exact"]["error"]
    # a worker that dies takes only its own scene's variants with it
    crashed = compare._worker(dict(base, scene="no_such_scene", mode="quality", out=str(tmp_path / "renders"),
                                   work=str(tmp_path / "w2"), result=str(tmp_path / "crash.json")),
                              compare.Progress(3, "crash"))
    assert all(v["status"] == "error" and "worker exited" in v["error"] for v in crashed.values())
    # a worker that hangs (as bpy 4.5 did at exit) is killed after the stall limit, not waited on forever
    hang = (sys.executable, "-c", "import time; print('PROGRESS 1', flush=True); time.sleep(300)")
    t0 = time.perf_counter()
    hung = compare._worker(dict(base, result=str(tmp_path / "hang.json"), mode="quality", out=str(tmp_path / "renders"),
                                work=str(tmp_path / "w3")), compare.Progress(3, "hang"), stall_timeout=2, command=hang)
    assert time.perf_counter() - t0 < 60
    assert all(v["status"] == "error" and "no progress for 2 s" in v["error"] for v in hung.values()), hung
    # the report is still written, with the failure in it
    spec = scenes.SCENES["disk"]
    r = compare_report.build(tmp_path, [spec], {"disk": [20.0]}, variants, {"disk": q}, {"disk": results["timing"]},
                             budget=0.5 / 255, settings={"resolution": [48, 36], "samples": 1, "repeats": 1, "threads": 1})
    compare_report.write(tmp_path, r)
    rows = {v["name"]: v for v in r["scenes"][0]["exponents"][0]["variants"]}
    assert rows["bogus/exact"]["status"] == "error" and rows["exact/map"]["status"] == "ok"
    assert "bogus/exact | error" in (tmp_path / "report.md").read_text()
    assert (tmp_path / "report.html").is_file()
