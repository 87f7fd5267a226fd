"""Instructions executed per pixel sample (harness.instructions, Valgrind's callgrind): a cost
figure that does not move, used where a cost relation must hold without flakiness. Slow (three
counted Blender processes) and version-independent: newest only."""
import sys
from pathlib import Path

import pytest

from conftest import NEWEST
from perturbed_brdf.core import brdf
from perturbed_brdf.harness import instructions, valgrind_request
from perturbed_brdf.jobs import bench_osl

pytestmark = pytest.mark.skipif(not NEWEST, reason="slow and version-independent: runs on the newest Blender")


def test_valgrind_is_installed_where_the_project_installs_it():
    assert instructions.valgrind(), instructions.MISSING


def test_the_summary_line_is_read_and_a_missing_one_is_an_error(tmp_path):
    f = tmp_path / "cg.out"
    f.write_text("events: Ir\nsummary: 123456789\ntotals: 123456789\n")
    assert instructions.total(f) == 123456789
    f.write_text("events: Ir\n")
    with pytest.raises(RuntimeError, match="no summary"):
        instructions.total(f)


def test_a_client_request_is_a_no_op_natively():
    assert valgrind_request.request(valgrind_request.RUNNING_ON_VALGRIND) == 0


#: A counted process without bpy: a "scene" whose render runs a loop of 1000 x samples steps,
#: its one variant counted by ``counted_variants`` (three dumps, the last two its counts).
_LOOP = """
import sys, types
from perturbed_brdf.harness import instructions
scene = types.SimpleNamespace(render=types.SimpleNamespace(), cycles=types.SimpleNamespace(samples=0),
                              update_tag=lambda: None)
def render():
    x = 0
    for i in range(1000 * scene.cycles.samples):
        x += i
if sys.argv[1] == "stale":  # a render that keeps its first samples, as untagged persistent data does
    first = []
    def render(_r=render):
        first.append(scene.cycles.samples)
        scene.cycles.samples = first[0]
        _r()
instructions.counted_variants(scene, render, [lambda: None] * int(sys.argv[2]))
"""


def test_only_the_two_renders_are_counted_and_a_stale_render_is_an_error(tmp_path):
    """count_pairs() under the real tool, without bpy: a variant's two counted dumps hold its loop
    renders alone (the interpreter's start-up, a hundred million instructions, is not in them, nor
    the settling render before them), the same count twice and for a second variant in the same
    process, and a HIGH render that kept the warm-up's samples is refused."""
    script = tmp_path / "loop.py"
    script.write_text(_LOOP)
    runs = [instructions.count_pairs([sys.executable, str(script), "ok", "1"], 1)[0],
            *instructions.count_pairs([sys.executable, str(script), "ok", "2"], 2)]
    lo, hi = runs[0]
    per_step = (hi - lo) / ((instructions.HIGH - instructions.LOW) * 1000)
    assert 10 < per_step < 1000, per_step  # a Python loop step: tens of instructions
    assert lo < 2 * instructions.LOW * 1000 * per_step, (lo, per_step)  # no start-up in the LOW count
    assert abs(hi / lo - instructions.HIGH / instructions.LOW) < 0.3, (lo, hi)  # nor the settling render
    assert abs(runs[1][1] - hi) / hi < 1e-3 and abs(runs[1][0] - lo) / lo < 1e-2, runs  # another process
    assert abs(runs[2][1] - hi) / hi < 1e-2 and abs(runs[2][0] - lo) / lo < 1e-2, runs  # its second variant
    with pytest.raises(RuntimeError, match="did not render its samples"):
        instructions.count_pairs([sys.executable, str(script), "stale", "1"], 1)


_KW = dict(size=instructions.SIZE, map_size=64, methods=list(brdf.METHODS), sines=["exact"], formats=["exr"],
           svm=True)


def test_two_counts_agree_a_specialized_tree_executes_fewer_than_the_generic_group_and_n_changes_nothing(
        tmp_path: Path):
    # two counted processes side by side (start-up runs uninstrumented; a process counts one
    # shading system), each as compare counts (one start-up, the rows in turn): the built tree,
    # then the same at two exponents; the built tree, then the generic group
    spec, generic = "exact/map exr svm", "exact/map exr svm-generic"
    tasks = {"first": bench_osl.count_task([(spec, None), (spec, 20.0), (spec, 200.0)], **_KW),
             "pair": bench_osl.count_task([(spec, None), (generic, None)], **_KW)}
    names = {"first": ["alone", "n20", "n200"], "pair": ["spec", "generic"]}
    r = {k: x for by in instructions.many_variants(tasks, names, bench_osl.COUNT_COMMAND, work=tmp_path,
                                                   jobs=2).values() for k, x in by.items()}
    assert all("per_sample" in x for x in r.values()), r
    alone, spec_, generic_, n20, n200 = (r[k]["per_sample"] for k in ("alone", "spec", "generic", "n20", "n200"))
    # a figure no neighbour moves: the same row in two processes whose scenes hold other rows'
    # materials (the generic group goes last: a row after it counted 1.6e-3 more, bench_osl)
    assert abs(spec_ - alone) / alone < 1e-3, (spec_, alone)
    # the generic group evaluates every switchable branch's nodes; the built tree only its own
    assert generic_ > 1.03 * spec_, (generic_, spec_)  # measured: 21 % more on the plane (48 px), against 1e-5 noise
    # compare times each variant at its scene's first exponent and shows it at every one: the
    # exponent is a parameter of the same shader (libm's pow takes a path per argument: not zero)
    assert abs(n20 - n200) / n20 < 3e-3, (n20, n200)


def test_every_task_is_counted_once_and_a_failure_is_a_result(tmp_path, monkeypatch):
    """many_variants(): one counted process a task, jobs at a time; each variant's two counts give
    its figure; a failed process fails its task's variants and no other (the counter is faked: a
    fixed cost plus samples x pixels x a per-variant cost)."""
    import json
    seen = []

    def fake(argv, pairs, timeout=0):
        t = json.loads(Path(argv[-1]).read_text())
        seen.append(t["name"])
        if t["name"] == "bad":
            raise RuntimeError("counted process failed")
        assert pairs == len(t["costs"])
        return [tuple(3_000_000 + n * instructions.SIZE ** 2 * c for n in (instructions.LOW, instructions.HIGH))
                for c in t["costs"]]
    monkeypatch.setattr(instructions, "count_pairs", fake)
    monkeypatch.setattr(instructions, "valgrind", lambda: "valgrind")
    tasks = {"a": {"name": "a", "costs": [5, 7]}, "c": {"name": "bad", "costs": [1]}, "e": {"name": "e", "costs": [3]}}
    names = {"a": ["a5", "a7"], "c": ["c1"], "e": ["e3"]}
    done = []
    r = instructions.many_variants(tasks, names, ["counted"], work=tmp_path, jobs=2,
                                   on_done=lambda k, x: done.append(k))
    assert r["a"]["a5"]["per_sample"] == pytest.approx(5) and r["a"]["a7"]["per_sample"] == pytest.approx(7)
    assert r["e"]["e3"]["per_sample"] == pytest.approx(3) and "failed" in r["c"]["c1"]["error"]
    assert sorted(seen) == ["a", "bad", "e"] and sorted(done) == ["a", "c", "e"] and list(r) == list(tasks)


def _package_copy(tmp_path: Path) -> Path:
    """The package's building layers and the shader folder beside it, as a clone has them."""
    import shutil
    src = Path(instructions.__file__).resolve().parents[1]
    dst = tmp_path / "clone" / "addon" / src.name
    for layer in ("core", "blender", "harness"):
        shutil.copytree(src / layer, dst / layer, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(src.parents[1] / "osl", tmp_path / "clone" / "osl")
    return dst


def test_a_cached_count_is_reused_and_a_changed_shader_source_is_counted_again(tmp_path, monkeypatch):
    """compare_counts.count: a second run takes every row from the cache and counts nothing; a
    changed shader file (the OSL the rows render) is a new key, so every row is counted again; a
    change to a file no render reads keeps the cache (the key is not just new every run). The
    counter is faked (a count per row name, a process a scene); the real one is the test below."""
    from types import SimpleNamespace
    from perturbed_brdf.harness import cache
    from perturbed_brdf.jobs import compare_counts, runner
    pkg = _package_copy(tmp_path)
    real_parts = cache.source_parts
    monkeypatch.setattr(cache, "source_parts", lambda package=None: real_parts(pkg))
    monkeypatch.setenv(cache.ENV, str(tmp_path / "cache"))
    monkeypatch.delenv(cache.ENV_OFF, raising=False)
    calls = []

    def fake(tasks, names, command, *, work, jobs=2, on_done=None, slots=None):
        calls.append({k: list(v) for k, v in names.items()})
        return {k: {n: instructions.per_sample(1000, 1000 + 16 * 4096 * (100 + len(n)), 4096) for n in v}
                for k, v in names.items()}
    monkeypatch.setattr(instructions, "many_variants", fake)
    monkeypatch.setattr(instructions, "valgrind", lambda: "valgrind")
    specs = [SimpleNamespace(name="disk"), SimpleNamespace(name="sphere")]
    exps = {"disk": [50.0], "sphere": [200.0]}
    rows = runner.plan(["isotropic", "exact"], ["exact"])

    def run(engine="cycles"):
        return compare_counts.count(specs, exps, rows, tmp_path / "work", engine=engine)
    first = run()
    assert len(calls) == 1 and sorted(calls[0]) == ["disk", "sphere"]
    # native renders in SVM beside OSL rows: not counted, and said why
    assert "native" not in calls[0]["disk"] and len(calls[0]["disk"]) == len(rows) - 1
    assert first["disk"]["native"] == {"not_counted": compare_counts.NATIVE_NOT_COUNTED}
    first = {s: {n: r for n, r in v.items() if n != "native"} for s, v in first.items()}
    assert all(not r["cached"] and r["per_sample"] == 100 + len(n) for s in first.values() for n, r in s.items())
    second = run()
    assert len(calls) == 1, "a warm run counted again"
    second = {s: {n: r for n, r in v.items() if n != "native"} for s, v in second.items()}
    assert all(r["cached"] for s in second.values() for r in s.values())
    assert {s: {n: r["per_sample"] for n, r in v.items()} for s, v in second.items()} == \
        {s: {n: r["per_sample"] for n, r in v.items()} for s, v in first.items()}
    (pkg.parent / "README.txt").write_text("not a source")  # no render reads it
    run()
    assert len(calls) == 1
    osl = next((pkg.parents[1] / "osl").glob("*.osl"))
    osl.write_text(osl.read_text() + "\n// a changed shader\n")
    third = run()
    assert len(calls) == 2 and sorted(calls[1]) == ["disk", "sphere"], calls
    assert all(not r["cached"] for s in third.values() for n, r in s.items() if n != "native")
    svm = run("svm")  # in SVM native is a row like the others: counted, last (it takes a bounce)
    assert len(calls) == 3 and calls[2]["disk"][-1] == "native" and len(calls[2]["disk"]) == len(rows)
    assert svm["disk"]["native"]["per_sample"] == 100 + len("native")


def test_compare_counts_every_row_once_and_a_second_run_takes_them_from_the_cache(tmp_path):
    """The real thing, small: compare's rows on the disk counted in one process (callgrind), every
    row with its count and ratio; the second run counts nothing and says so in the report."""
    import json
    import os
    import subprocess
    from conftest import ROOT
    env = dict(os.environ, PERTURBED_BRDF_CACHE=str(tmp_path / "cache"))
    env.pop("PERTURBED_BRDF_NO_CACHE", None)
    args = [sys.executable, "-m", "perturbed_brdf.cli", "compare", "--quick", "--instructions", "--no-timing",
            "--scene", "disk", "--variants", "exact/map cos_dxdy", "--truth-samples", "0"]
    runs = []
    for i in (1, 2):
        out = tmp_path / f"run{i}"
        p = subprocess.run([*args, "--out", str(out)], capture_output=True, text=True, timeout=900, cwd=ROOT, env=env)
        assert p.returncode == 0, p.stderr[-3000:]
        runs.append((json.loads((out / "results.json").read_text()), (out / "report.md").read_text(), p.stderr))
    (r1, md1, err1), (r2, md2, err2) = runs
    block1, block2 = r1["scenes"][0]["exponents"][0], r2["scenes"][0]["exponents"][0]
    assert block1["reference"]["instructions_per_sample"] > 1000
    native, mine = block1["variants"]
    assert mine["instructions_per_sample"] > 1000 and mine["instructions_ratio"] > 0.5, mine
    # native renders in SVM: no count beside OSL rows, and the report says why
    assert "instructions_per_sample" not in native and native["instructions_not_counted"]
    assert f"`native` has no count: it {native['instructions_not_counted']}." in md1
    for v in [block1["reference"], mine]:
        # the LOW render is its samples and little else: no shader compiled in it (a driven
        # material compiled again each render: 168 M instructions against 39 M for 4 samples)
        low = instructions.LOW * instructions.SIZE ** 2 * v["instructions_per_sample"]
        assert v["instructions_counts"][0] < 1.5 * low, (v["name"], v["instructions_counts"], low)
    assert "counted in this run" in md1 and "counted (2 rows" in err1
    assert "2 rows' instruction counts from the cache" in err2 and "all 2 rows from the cache" in md2
    assert [v.get("instructions_per_sample") for v in [block2["reference"], *block2["variants"]]] == \
        [v.get("instructions_per_sample") for v in [block1["reference"], *block1["variants"]]]


def test_the_report_names_the_rows_cheaper_by_count_the_front_by_count_and_where_the_clock_disagrees():
    """compare_report.count_marks on made-up rows: cheaper than classic by count beyond the count's
    resolution; the front by count and error; a clock interval wholly on the other side of 1 from
    the count ratio is named, one that straddles 1 or agrees is not."""
    from perturbed_brdf.reports import compare_report as cr

    def row(name, count, err, interval=None):
        return {"name": name, "status": "ok", "role": "variant", "instructions_ratio": count, "rmse": err,
                "ratio_interval": interval}
    rows = [row("iso", 0.85, 0.3, [0.70, 0.90]),  # cheaper by both
            row("exact", 0.9995, 0.001, [0.90, 1.10]),  # the same cost by count: within 1e-3
            row("dearer", 1.02, 0.002, [0.80, 0.95]),  # the count says dearer, the clock cheaper
            row("slow", 0.95, 0.5, [1.05, 1.20]),  # the count says cheaper, the clock dearer
            row("worse", 0.90, 0.6, [0.85, 0.95]),  # dominated by iso: dearer and worse
            dict(row("native", 0.5, 0.0), role="context")]  # not a variant: never marked
    m = cr.count_marks(rows)
    assert m["cheaper_by_count"] == ["iso", "slow", "worse"]
    assert m["front_by_count"] == ["iso", "exact"]  # iso beats slow and worse on both; exact beats dearer
    assert m["clock_disagrees"] == ["dearer", "slow"]
    assert rows[0]["pareto_count"] and not rows[4]["pareto_count"] and "pareto_count" not in rows[5]
    block = {"variants": rows, **m}
    line = " ".join(cr.count_lines(block))
    assert "`iso` (0.850)" in line and "`dearer` (count 1.020, clock" in line
    assert cr.front_cell({"pareto": True, "pareto_count": True}) == "yes, count"


def test_counted_processes_share_the_quality_phases_slots_and_start_after_its_tasks():
    """compare runs the counts beside the quality renders: never more processes than ``jobs``
    at once, and no counted process before every quality task holds its slot (the quality renders
    start first; the counts fill the cores the last scenes leave idle)."""
    import threading
    import time
    from perturbed_brdf.jobs.compare import _AfterQuality
    slots, started = threading.BoundedSemaphore(2), threading.Semaphore(0)
    gate = _AfterQuality(slots, started, 3)
    lock = threading.Lock()
    state = {"running": 0, "most": 0, "quality_started": 0, "early": []}

    def work(kind):
        with lock:
            state["running"] += 1
            state["most"] = max(state["most"], state["running"])
            if kind == "count" and state["quality_started"] < 3:
                state["early"].append(state["quality_started"])
        time.sleep(0.02)
        with lock:
            state["running"] -= 1

    def quality():
        with slots:
            with lock:
                state["quality_started"] += 1
            started.release()
            work("quality")

    def count():
        with gate:
            work("count")
    threads = [threading.Thread(target=count) for _ in range(3)] + [threading.Thread(target=quality) for _ in range(3)]
    for t in threads:  # the counts asked first: they must still wait
        t.start()
    for t in threads:
        t.join(timeout=10)
    assert state["most"] <= 2 and not state["early"], state
    assert state["quality_started"] == 3 and state["running"] == 0
