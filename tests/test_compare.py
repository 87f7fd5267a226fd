"""The comparison report (quick): structure, numbers consistent with the saved images, the
auto choice and the Pareto front marked, and the page in a real headless browser."""
import contextlib
import io
import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from scipy import stats

from conftest import BPY_VERSION_STR, NEWEST, ROOT
from perturbed_brdf.core import imageio
from perturbed_brdf.harness import scenes, timing
from perturbed_brdf.harness.scenes import Variant


def srgb8(linear):
    """8-bit sRGB display values, written out independently of harness.metrics."""
    x = np.clip(linear.astype(np.float64), 0, 1)
    v = np.where(x <= 0.0031308, x * 12.92, 1.055 * x ** (1 / 2.4) - 0.055)
    return np.round(v * 255)


# The timing phase (most of a quick compare: 66 s of its 78 s) is harness code that renders what
# the rows render: the same on every Blender and on every scene, so the rows of all three scenes
# are compared untimed, and the timing's checks run on the newest on one scene, timed.
TIMED = NEWEST
timed_only = pytest.mark.skipif(not TIMED, reason="the timing phase is version-independent: the newest Blender only")


def _quick_compare(out, *extra):
    p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "compare", "--out", str(out), "--quick", *extra],
                       capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    return out, json.loads((out / "results.json").read_text())


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """Every built-in scene's rows, untimed."""
    return _quick_compare(tmp_path_factory.mktemp("compare"), "--no-timing")


@pytest.fixture(scope="module")
def timed(tmp_path_factory):
    """One scene's rows, timed (the disk: its timing phase is the shortest, 15 s of the three's 57)."""
    return _quick_compare(tmp_path_factory.mktemp("compare_timed"), "--scene", "disk")


def test_report_files_and_structure(report):
    out, r = report
    for f in ("report.html", "report.md", "results.json", "speed_vs_error.png"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0
    assert [s["name"] for s in r["scenes"]] == list(scenes.SCENES)
    assert r["settings"]["quick"] and r["machine"]["cpu"] and r["versions"]["bpy"] == BPY_VERSION_STR
    for s in r["scenes"]:
        for x in s["exponents"]:
            names = [v["name"] for v in x["variants"]]
            assert "native" in names and "exact/map" in names and "isotropic/cubic" in names
            for v in x["variants"]:
                assert v["status"] == "ok", v
                assert (out / v["image"]).is_file() and (out / v["diff_image"]).is_file()


@timed_only
def test_every_ratio_and_interval_is_recomputed_from_the_measurements(timed):
    out, r = timed
    assert [s["name"] for s in r["scenes"]] == ["disk"]
    for s in r["scenes"]:
        for x in s["exponents"]:
            assert x["reference"]["status"] == "ok" and x["reference"]["median_s"] > 0
            info = r["timing"]["per_scene"][s["name"]]
            clock = r["timing"]["primary_clock"]
            ref_ms = x["reference"]["measurements"]
            assert len(ref_ms) >= 1 + 2 * timing.MIN_PAIRS  # R V R ...: at least two pairs a variant

            def slope(m):  # the per-sample cost, refitted with numpy
                return float(np.polyfit(m["counts"], m[clock], 1)[0])

            def logs(v):  # each pair: the variant's sweep over the mean of the reference sweeps around it
                return [math.log(slope(m) / (0.5 * (slope(ref_ms[m["before"]]) + slope(ref_ms[m["after"]]))))
                        for m in v["measurements"]]
            every = {v["name"]: logs(v) for v in x["variants"]}
            df = sum(len(lg) - 1 for lg in every.values())
            sd = math.sqrt(sum(((np.array(lg) - np.mean(lg)) ** 2).sum() for lg in every.values()) / df)
            for v in x["variants"]:
                n = len(v["measurements"])
                assert n == info["pairs"][Variant(v["timed_at_exponent"], v["name"]).key] >= timing.MIN_PAIRS
                assert len(v["times_s"]) == n and all(m["counts"] == [1, 4, 16] for m in v["measurements"])
                lg = np.array(every[v["name"]])
                assert v["ratio_to_reference"] == pytest.approx(math.exp(lg.mean()), rel=1e-9)
                half = stats.t.ppf(0.975, df) * sd / math.sqrt(n)  # the pooled 95 % interval, with scipy's t
                low, high = v["ratio_interval"]
                assert low == pytest.approx(math.exp(lg.mean() - half), rel=1e-3)
                assert high == pytest.approx(math.exp(lg.mean() + half), rel=1e-3)
    assert r["timing"]["load"]["measured"] and r["timing"]["load_before"]["wall_s"] > 0.5
    md = (out / "report.md").read_text()
    assert md.splitlines()[2].startswith(("The machine was quiet", "**The machine was busy"))


def test_metrics_recomputed_from_the_saved_renders_match(report):
    out, r = report
    for s in r["scenes"]:
        x = s["exponents"][0]
        ref = imageio.read_image(out / "renders" / s["name"] / f"{Variant(x['exponent'], 'classic').stem}.exr")[0][..., :3]
        for v in x["variants"]:
            img = imageio.read_image(out / "renders" / s["name"] / f"{Variant(x['exponent'], v['name']).stem}.exr")[0][..., :3]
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


@timed_only
def test_pareto_auto_and_cheapest_identical_are_consistent(timed):
    _, r = timed
    for s in r["scenes"]:
        for x in s["exponents"]:
            every = [v for v in x["variants"] if v["role"] == "variant"]
            # the per-sample cost is never undefined: every variant has a ratio, even in --quick
            cand = [v for v in every if "ratio_interval" in v]
            assert cand == every
            # faster only when the intervals say so: b beats a if b's interval lies below a's
            def beats(b, a):
                return b["ratio_interval"][1] < a["ratio_interval"][0]
            front = [not any((b["rmse"] <= a["rmse"] and beats(b, a)) or (b["rmse"] < a["rmse"] and not beats(a, b))
                             for b in cand if b is not a) for a in cand]
            assert [bool(v.get("pareto")) for v in cand] == front
            assert any(front)
            # exact: sin dg from the map; renormalized where the camera minifies it (above 1.01 texels a pixel)
            minified = x["footprint"]["max_texels_per_pixel"] > 1.01
            assert set(x["auto"]) == {"isotropic", "signed", "exact"}
            assert x["auto"]["exact"] == ("exact/map renormalize" if minified else "exact/map")
            for m, n in x["auto"].items():
                assert next(v for v in every if v["name"] == n)["auto"]
            ident = [v for v in cand if v["share_8bit_differs"] == 0]
            if ident:
                # by intervals at a family-wise 1 % (Bonferroni over the others), recomputed with scipy's t
                clock = r["timing"]["primary_clock"]

                def widened(v):
                    iv = v["timing"][f"per_sample_{clock}"]
                    se = math.log(iv["high"] / iv["ratio"]) / stats.t.ppf(0.975, iv["pooled_df"])
                    h = stats.t.ppf(1 - 0.01 / max(1, len(ident) - 1), iv["pooled_df"]) * se
                    return iv["ratio"] * math.exp(-h), iv["ratio"] * math.exp(h)
                unbeaten = [a for a in ident if not any(widened(b)[1] < widened(a)[0] for b in ident if b is not a)]
                counted = all(v.get("instructions_per_sample") for v in unbeaten)
                cheapest = (unbeaten[0] if len(unbeaten) == 1 or not counted else
                            min(unbeaten, key=lambda v: v["instructions_per_sample"]))
                assert x["cheapest_identical"] == cheapest["name"] and x["cheapest_identical_rule"]
                assert set(x["cheapest_identical_tied"]) == {v["name"] for v in ident if v is not cheapest
                                                             and not beats(cheapest, v)}
            else:
                assert x["cheapest_identical"] is None


@timed_only
def test_page_loads_in_headless_chromium_with_every_image(timed, tmp_path):
    out, _ = timed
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
           "--sines", "exact", "--no-timing", "--out", str(tmp_path / "r")]  # rows, not times, are asked here
    p = subprocess.run(cmd + ["--height", str(h)], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    r = json.loads((tmp_path / "r" / "results.json").read_text())
    assert [s["name"] for s in r["scenes"]] == ["disk", "user"]
    user = r["scenes"][1]["exponents"][0]
    assert all(v["status"] == "ok" for v in user["variants"]) and user["reference"]["status"] == "ok"
    for extra, words in ((["--height", str(tmp_path / "missing.png")], "not found"),
                         (["--height", str(h), "--normal", str(h)], "not both"),
                         (["--repeats", "0"], "at least 1"),
                         (["--no-shadows"], "for --engine eevee")):
        p = subprocess.run(cmd + extra, capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert p.returncode == 2 and words in p.stderr, p.stderr


def test_a_worker_ends_with_the_compare_that_is_stopped_under_it(tmp_path):
    """Ctrl-C or SIGTERM (the CLI's Cancelled) while a worker renders: the worker is killed
    before the exception goes on, not left rendering (it died only at its next progress line,
    a render later). Power: the stand-in worker sleeps a minute."""
    from perturbed_brdf.jobs import runner
    pid_file = tmp_path / "pid"
    worker = (sys.executable, "-c", f"import os, time; open({str(pid_file)!r}, 'w').write(str(os.getpid()))\n"
                                    "print('PROGRESS 1', flush=True); time.sleep(60)")

    class Stopped(runner.Progress):
        def step(self, n=1):
            raise KeyboardInterrupt  # as the signal arrives while the worker renders
    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        runner.run_worker({"result": str(tmp_path / "r.json")}, Stopped(1, "stop"), command=worker)
    assert time.perf_counter() - t0 < 30
    pid = int(pid_file.read_text())
    with pytest.raises(ProcessLookupError):  # killed and reaped: no such process any more
        os.kill(pid, 0)


def test_a_failed_variant_and_a_crashed_worker_are_results_not_the_end(tmp_path):
    from perturbed_brdf.jobs import compare
    from perturbed_brdf.reports import compare_report
    variants = [v for v in compare.plan(["exact"], ["exact"]) if v["name"] in ("classic", "exact/map")]
    variants.append({"name": "bogus/exact", "method": "bogus", "sine_g": "exact", "sine_dg": "exact", "role": "variant"})
    # 96 x 72 px at 32 samples: a sweep's slope stands clear of a busy machine's noise (at 48 x 36
    # and 16 samples the per-sample cost was a third of it, and CI once failed classic's timing)
    base = {"scene": "disk", "exponents": [20.0], "variants": variants, "resolution": [96, 72], "samples": 32,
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
                             budget=0.5 / 255, settings={"resolution": [96, 72], "samples": 32, "repeats": 1, "threads": 1})
    compare_report.write(tmp_path, r)
    rows = {v["name"]: v for v in r["scenes"][0]["exponents"][0]["variants"]}
    assert rows["bogus/exact"]["status"] == "error" and rows["exact/map"]["status"] == "ok"
    assert "bogus/exact | error" in (tmp_path / "report.md").read_text()
    assert (tmp_path / "report.html").is_file()
    # and the job's exit status says so: 1, and the failed row named in one line
    r["durations"] = {"total_s": 1.0}
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()) as out:
        assert compare.finish(r, tmp_path, strict=False) == 1
    failed = [ln for ln in err.getvalue().splitlines() if ln.startswith("compare: FAILED")]
    assert failed == [f"compare: FAILED disk n = 20 bogus/exact: {rows['bogus/exact']['error'].splitlines()[-1].strip()}"], err.getvalue()
    assert "; 1 renders failed" in out.getvalue()
    r["scenes"][0]["exponents"][0]["variants"] = [v for v in r["scenes"][0]["exponents"][0]["variants"]
                                                  if v["status"] == "ok"]
    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        assert compare.finish(r, tmp_path, strict=False) == 0


def _synthetic_report(n_scenes):
    v = {"name": "exact/map", "method": "exact", "role": "variant", "status": "ok", "ratio_to_reference": 0.9,
         "ratio_interval": [0.85, 0.95], "rmse": 0.01, "pareto": True}
    return {"scenes": [{"name": f"scene{i}", "title": f"Scene {i}", "exponents": [
                {"exponent": 20.0, "reference": {"median_s": 0.2}, "variants": [dict(v)], "auto": {},
                 "cheapest_identical": None, "auto_on_front": {}}]} for i in range(n_scenes)],
            "settings": {"resolution": [8, 8], "samples": 2, "repeats": None, "threads": 1},
            "machine": {"cpu": "test"}, "timing": {}}


def test_any_number_of_scenes_plots_and_a_plot_failure_loses_nothing(tmp_path, monkeypatch):
    from perturbed_brdf.reports import compare_report
    r = _synthetic_report(6)  # more scenes than any fixed palette had colours for
    compare_report.plot(r, tmp_path / "six.png")
    assert (tmp_path / "six.png").stat().st_size > 1000

    def broken(*a, **k):
        raise KeyError("scene9")
    monkeypatch.setattr(compare_report, "plot", broken)
    compare_report.write(tmp_path, r)
    assert "KeyError" in json.loads((tmp_path / "results.json").read_text())["plot_error"]
    assert (tmp_path / "report.md").is_file() and "could not be drawn" in (tmp_path / "report.html").read_text()


def test_the_auto_choice_is_computed_once_per_question():
    from perturbed_brdf.core import accuracy
    accuracy._worst_errors.cache_clear()
    first = accuracy.auto_sine(73.0)
    first[1]["candidates"].clear()  # a caller that edits its answer changes nobody else's
    again = accuracy.auto_sine(73.0)
    info = accuracy._worst_errors.cache_info()
    assert info.hits == 1 and info.misses == 1
    assert again[0] == first[0] and len(again[1]["candidates"]) == len(accuracy.sines.SINE_NAMES)
    # and the cached answer is the computed one
    assert again[1]["candidates"][1]["worst_error"] == accuracy.worst_radiance_error(again[1]["candidates"][1]["sine"], 73.0)


def _psnr(a, b):
    d = a.astype(np.float64) - b
    rmse = math.sqrt(float(np.mean(d * d)))
    return rmse, (None if rmse == 0 else 20 * math.log10(1 / rmse))


def test_every_row_is_measured_against_a_truth_that_meets_its_criterion(report):
    """The truth: classic in Cycles on the packed map, two seeds rendered in rounds from 4 x the
    rows' samples up to at most 64 x (the last round is the truth); every row's error against
    their mean recomputed here, and the stated criterion met with the rounds' safety factor."""
    out, r = report
    for s in r["scenes"]:
        for x in s["exponents"]:
            t = x["truth"]
            rows_samples = r["settings"]["samples"]
            assert t["rounds"][0] == 4 * rows_samples and t["rounds"][-1] == t["samples"] <= 64 * rows_samples
            assert t["rounds"] == sorted(set(t["rounds"])) and t["seeds"] == [2 * len(t["rounds"]) - 1,
                                                                             2 * len(t["rounds"])]
            # stopped by the safety factor (1.1 x the criterion's 10) or the cap
            assert t["margin"] >= 11 or t["samples"] == 64 * rows_samples
            a, b = (imageio.read_image(out / p)[0][..., :3].astype(np.float64) for p in t["renders"])
            truth = (a + b) / 2
            noise = _psnr(a, b)[0] / 2
            assert noise == pytest.approx(t["noise_rmse"], rel=1e-9)
            rows = [x["reference"], *x["variants"]]
            for v in rows:
                img = imageio.read_image(out / v["render"])[0][..., :3]
                rmse, psnr = _psnr(img, truth)
                assert rmse == pytest.approx(v["vs_truth"]["rmse"], rel=1e-9)
                assert psnr == pytest.approx(v["vs_truth"]["psnr_db"], abs=1e-9)
            smallest = min(v["vs_truth"]["rmse"] for v in rows)
            assert t["converged"] and smallest / noise >= 10 and t["margin"] == pytest.approx(smallest / noise)
    md = (out / "report.md").read_text()
    assert md.count("Truth: OSL, classic, packed normal map") == sum(len(s["exponents"]) for s in r["scenes"])
    assert "| RMSE vs truth | PSNR vs truth |" in md


def test_a_truth_with_too_few_samples_fails_its_criterion(tmp_path):
    """The criterion has power: a truth of the rows' own samples is as noisy as they are."""
    p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "compare", "--out", str(tmp_path), "--quick",
                        "--scene", "disk", "--methods", "exact", "--sines", "exact", "--variants", "exact/map",
                        "--no-timing", "--truth-samples", "4"], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    x = json.loads((tmp_path / "results.json").read_text())["scenes"][0]["exponents"][0]
    assert x["truth"]["samples"] == 4 and not x["truth"]["converged"] and x["truth"]["margin"] < 3
    assert "**does not meet** the criterion" in (tmp_path / "report.md").read_text()
    assert all("ratio_to_reference" not in v for v in x["variants"])  # --no-timing: no times


def test_file_maps_are_mip_mapped_by_osl_and_renormalizing_restores_classic(tmp_path):
    """--maps file: OSL reads the maps through OpenImageIO's texture system, which mip-maps
    them; exact on cos_dxdy renormalized is then classic on the same filtered normal map."""
    p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "compare", "--out", str(tmp_path), "--quick",
                        "--maps", "file", "--scene", "disk", "--methods", "exact", "--sines", "exact", "--variants",
                        "exact/map cos_dxdy", "exact/map cos_dxdy renormalize", "--no-timing"],
                       capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    r = json.loads((tmp_path / "results.json").read_text())
    assert r["settings"]["maps"] == "file" and r["settings"]["filters"]
    x = r["scenes"][0]["exponents"][0]
    by = {v["name"]: v for v in x["variants"]}
    assert by["exact/map cos_dxdy renormalize"]["psnr_db"] > 90
    assert by["exact/map cos_dxdy"]["psnr_db"] < by["exact/map cos_dxdy renormalize"]["psnr_db"] - 30
    assert x["auto"]["exact"] == "exact/map renormalize" and x["footprint"]["max_texels_per_pixel"] > 1.5
    assert "file maps (OpenImageIO's texture system mip-maps them" in (tmp_path / "report.md").read_text()
