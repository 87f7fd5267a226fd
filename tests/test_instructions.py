"""Instructions executed per pixel sample (harness.instructions, Valgrind's cachegrind): a cost
figure that does not move, used where a cost relation must hold without flakiness. Slow (every
instruction of two Blender processes per row is counted) and version-independent: newest only."""
from pathlib import Path

import pytest

from conftest import NEWEST
from perturbed_brdf.core import brdf
from perturbed_brdf.harness import instructions
from perturbed_brdf.jobs import bench_osl

pytestmark = pytest.mark.skipif(not NEWEST, reason="slow and version-independent: runs on the newest Blender")


def test_valgrind_is_installed_where_the_project_installs_it():
    assert instructions.valgrind(), instructions.MISSING


def test_the_summary_line_is_read_and_a_missing_one_is_an_error(tmp_path):
    f = tmp_path / "cg.out"
    f.write_text("desc: I1 cache: none\ncmd: python\nevents: Ir\nsummary: 123456789\n")
    assert instructions.total(f) == 123456789
    f.write_text("events: Ir\n")
    with pytest.raises(RuntimeError, match="no summary"):
        instructions.total(f)


def _bench(name, exponent=None):
    return bench_osl.count_task(name, size=instructions.SIZE, map_size=64, methods=list(brdf.METHODS),
                                sines=["exact"], formats=["exr"], svm=True, exponent=exponent)


def test_two_counts_agree_a_specialized_tree_executes_fewer_than_the_generic_group_and_n_changes_nothing(
        tmp_path: Path):
    # "again" and "n200" count their HIGH render only, against the LOW of the task they repeat:
    # eight counted processes, not ten (each is mostly bpy's start-up: 2.4 billion instructions)
    r = instructions.many({"spec": _bench("exact/map exr svm"),
                           "again": dict(_bench("exact/map exr svm"), **{instructions.LOW_FROM: "spec"}),
                           "generic": _bench("exact/map exr svm-generic"),
                           "n20": _bench("exact/map exr", 20.0),
                           "n200": dict(_bench("exact/map exr", 200.0), **{instructions.LOW_FROM: "n20"})},
                          bench_osl.COUNT_COMMAND, work=tmp_path, jobs=2)
    assert r["again"]["low_shared"] and r["again"]["total_low"] == r["spec"]["total_low"]
    spec, again, generic, n20, n200 = (r[k]["per_sample"] for k in ("spec", "again", "generic", "n20", "n200"))
    assert abs(spec - again) / spec < 1e-3, (spec, again)  # a figure no neighbour moves
    # the generic group evaluates every switchable branch's nodes; the built tree only its own
    assert generic > 1.03 * spec, (generic, spec)  # measured: 6 % more on the plane, against 0.1 % noise
    # compare times each variant at its scene's first exponent and shows it at every one: the
    # exponent is a parameter of the same shader (libm's pow takes a path per argument: not zero)
    assert abs(n20 - n200) / n20 < 3e-3, (n20, n200)


def test_counts_are_shared_scheduled_and_a_failure_is_a_result(tmp_path, monkeypatch):
    """many(): a LOW_FROM task is counted at HIGH only, against the LOW of the task it names;
    a failed count fails the tasks that need it and no other (the counter is faked: start-up
    plus samples x pixels x a per-task cost)."""
    import json
    seen = []

    def fake(argv, timeout=0):
        t = json.loads(Path(argv[-1]).read_text())
        seen.append((t["name"], t["samples"]))
        if t["name"] == "bad":
            raise RuntimeError("counted process failed")
        return 3_000_000 + t["samples"] * instructions.SIZE ** 2 * t["cost"]
    monkeypatch.setattr(instructions, "count", fake)
    monkeypatch.setattr(instructions, "valgrind", lambda: "valgrind")
    tasks = {"a": {"name": "a", "cost": 5}, "b": {"name": "b", "cost": 7, instructions.LOW_FROM: "a"},
             "c": {"name": "bad", "cost": 1}, "d": {"name": "d", "cost": 2, instructions.LOW_FROM: "c"},
             "e": {"name": "e", "cost": 3}}
    r = instructions.many(tasks, ["counted"], work=tmp_path, jobs=2)
    lo, hi = instructions.LOW, instructions.HIGH
    assert r["a"]["per_sample"] == 5 and r["e"]["per_sample"] == 3 and not r["a"]["low_shared"]
    # b's LOW is a's: its figure carries b's HIGH over a's LOW, so a true difference shows, amplified
    assert r["b"]["low_shared"] and r["b"]["per_sample"] == pytest.approx((7 * hi - 5 * lo) / (hi - lo))
    assert "failed" in r["c"]["error"] and "failed" in r["d"]["error"]
    assert sorted(seen) == sorted([("a", lo), ("a", hi), ("b", hi), ("bad", lo), ("bad", hi), ("d", hi),
                                   ("e", lo), ("e", hi)])
