"""The timing protocol (harness.timing): per-sample cost, paired intervals, interval-aware Pareto
front, the steadier clock, adaptive repeats, and load measured from outside our process."""
import json
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import ROOT
from perturbed_brdf.harness import timing


def _m(fixed, per_sample, samples=16, noise=0.0, rng=None, cpu_scale=1.0):
    e = (rng.normal(0, noise, 2) if rng is not None else np.zeros(2))
    lo, hi = fixed + per_sample * 1 + e[0], fixed + per_sample * samples + e[1]
    return timing.Measurement(lo, hi, lo * cpu_scale, hi * cpu_scale, 1, samples)


def test_per_sample_cost_removes_the_fixed_cost_that_pulls_ratios_toward_one():
    # the numbers of the issue: 0.07 s fixed per render, shading 0.8x classic's per sample
    ref = [_m(0.07, 0.01) for _ in range(3)]
    var = [_m(0.07, 0.008) for _ in range(3)]
    rs = timing.ratios({"ref": ref, "var": var}, "ref")["var"]
    assert rs["per_sample_wall"]["ratio"] == pytest.approx(0.8, abs=1e-12)
    e2e = (0.07 + 16 * 0.008) / (0.07 + 16 * 0.01)
    assert rs["end_to_end_wall"]["ratio"] == pytest.approx(e2e, abs=1e-12) and e2e > 0.85


def test_intervals_cover_the_truth_and_shrink_with_repeats():
    rng = np.random.default_rng(1)
    hits, widths = {3: 0, 12: 0}, {}
    for n in (3, 12):
        for trial in range(60):
            ref = [_m(0.07, 0.01, noise=0.004, rng=rng) for _ in range(n)]
            var = [_m(0.07, 0.008, noise=0.004, rng=rng) for _ in range(n)]
            iv = timing.ratio_interval([m.value("per_sample", "wall") for m in var],
                                       [m.value("per_sample", "wall") for m in ref])
            assert iv["low"] <= iv["ratio"] <= iv["high"] and iv["repeats"] == n
            widths.setdefault(n, []).append(iv["half_width_rel"])
            hits[n] += iv["low"] <= 0.8 <= iv["high"]
    assert np.median(widths[12]) < 0.5 * np.median(widths[3])
    assert hits[3] >= 50 and hits[12] >= 50  # of 60 each: 95 % intervals, even from three repeats


def test_pairing_cancels_drift_shared_by_a_repeat():
    # every render of repeat i is slower by the same factor (a busy neighbour, a warm CPU)
    drift = [1.0, 1.6, 0.7, 1.3, 0.9]
    ref = [_m(0.07 * d, 0.01 * d) for d in drift]
    var = [_m(0.07 * d, 0.009 * d) for d in drift]
    iv = timing.ratios({"ref": ref, "var": var}, "ref")["var"]["per_sample_wall"]
    assert iv["ratio"] == pytest.approx(0.9) and iv["high"] - iv["low"] < 1e-12
    # unpaired medians would not see the pairing: the spread of either alone is wide
    alone = [m.value("per_sample", "wall") for m in var]
    assert (max(alone) - min(alone)) / np.median(alone) > 0.5


def test_pareto_front_counts_faster_only_beyond_the_intervals():
    iv = lambda r, w: {"ratio": r, "low": r - w, "high": r + w}  # noqa: E731
    pts = [(iv(0.80, 0.05), 0.30),   # a: cheapest, worst
           (iv(0.83, 0.05), 0.10),   # b: same speed as a within the intervals, far better: dominates a
           (iv(1.00, 0.02), 0.01),   # c: slower beyond doubt, better: on the front
           (iv(1.10, 0.02), 0.01)]   # d: as good as c and slower beyond doubt: dominated
    assert timing.pareto_front(pts) == [False, True, True, False]
    # the plain medians would have kept a (fastest point)
    from perturbed_brdf.core import accuracy
    assert accuracy.pareto_front([(p[0]["ratio"], p[1]) for p in pts])[0]


def test_the_steadier_clock_is_primary():
    rng = np.random.default_rng(2)
    ms = {"ref": [], "var": []}
    for _ in range(6):
        for k, ps in (("ref", 0.01), ("var", 0.008)):
            lo_c, hi_c = 0.07 + ps, 0.07 + 16 * ps  # CPU steady, wall noisy
            w = rng.normal(0, 0.01, 2)
            ms[k].append(timing.Measurement(lo_c + abs(w[0]), hi_c + abs(w[1]), lo_c, hi_c, 1, 16))
    assert timing.primary_clock([timing.ratios(ms, "ref")]) == "cpu"


def test_adaptive_repeats_stop_when_converged_and_report_what_did_not():
    rng = np.random.default_rng(3)
    noise = {"ref": 0.0, "steady": 0.0, "noisy": 0.02}

    def measure(key, warm_up):
        time.sleep(0.01)
        return _m(0.07, {"ref": 0.01, "steady": 0.009, "noisy": 0.012}[key], noise=noise[key], rng=rng)
    ms, info = timing.run_repeats(["ref", "steady"], measure, lambda k: "ref", budget_s=60)
    assert info["stopped"] == "converged" and info["repeats"] == timing.MIN_REPEATS and info["unconverged"] == []
    ms, info = timing.run_repeats(["ref", "noisy"], measure, lambda k: "ref", budget_s=0.05)
    assert info["stopped"] == "time budget" and info["unconverged"] == ["noisy"]
    assert info["repeats"] == timing.MIN_REPEATS  # never fewer, however small the budget
    ms, info = timing.run_repeats(["ref", "noisy"], measure, lambda k: "ref")  # no budget: capped
    assert info["stopped"] == "max repeats" and info["repeats"] == timing.MAX_REPEATS
    ms, info = timing.run_repeats(["ref", "noisy"], measure, lambda k: "ref", repeats=5)
    assert info["repeats"] == 5 and len(ms["noisy"]) == 5 and info["stopped"] == "fixed repeats"

    flags = []

    def spy(key, warm_up):
        flags.append(warm_up)
        return measure(key, warm_up)
    timing.run_repeats(["ref", "steady"], spy, lambda k: "ref", repeats=3)
    assert flags == [True, True] + [False] * 4  # the warm-up render only in the first repeat

    def broken(key, warm_up):
        if key == "bad":
            raise RuntimeError("no shader")
        return measure(key, warm_up)
    ms, info = timing.run_repeats(["ref", "bad"], broken, lambda k: "ref", repeats=2)
    assert info["failed"] == {"bad": "RuntimeError: no shader"} and ms["bad"] == []


BUSY = "import time\nt = time.time() + 120\nwhile time.time() < t:\n    pass\n"


def test_load_meter_sees_another_process_and_not_its_own_work():
    meter = timing.LoadMeter()
    x = 0.0
    t = time.perf_counter()
    while time.perf_counter() - t < 1.0:  # our own work is not load
        x += 1.0
    quiet = meter.stop()
    spinner = subprocess.Popen([sys.executable, "-c", BUSY])
    try:
        time.sleep(0.3)
        meter.start()
        time.sleep(1.5)
        loaded = meter.stop()
    finally:
        spinner.kill()
        spinner.wait()
    cores = loaded["cores"]

    def processes(rec):  # others less the hypervisor's steal, which varies on its own
        return rec["others_share"] - rec["steal_share"]
    assert processes(loaded) - processes(quiet) > 0.6 / cores  # one busy core of `cores`
    assert timing.busy([loaded])["busy"] and loaded["own_cpu_s"] < 0.2


def test_the_protocol_under_load_flags_the_run(tmp_path):
    """A reduced comparison timed quietly and beside a busy process on one core: the loaded
    run's report says so (first line, JSON, --strict exit 3), and the quiet one's load record
    is clearly lower. (Whether the intervals still contain the quiet ratios is reported in the
    issue note, measured: it is not what the protocol promises.)"""
    cmd = [sys.executable, "-m", "perturbed_brdf.cli", "compare", "--quick", "--scene", "disk", "--methods", "exact",
           "--sines", "exact", "--repeats", "3", "--jobs", "1"]
    runs = {}
    for name in ("quiet", "loaded"):
        spinner = subprocess.Popen([sys.executable, "-c", BUSY]) if name == "loaded" else None
        try:
            p = subprocess.run(cmd + ["--out", str(tmp_path / name)] + (["--strict"] if spinner else []),
                               capture_output=True, text=True, timeout=600, cwd=ROOT)
        finally:
            if spinner:
                spinner.kill()
                spinner.wait()
        runs[name] = (p, json.loads((tmp_path / name / "results.json").read_text()))
    (pq, q), (pl, lo) = runs["quiet"], runs["loaded"]
    assert pl.returncode == 3 and "busy while timing" in pl.stderr, pl.stderr[-2000:]
    assert lo["timing"]["load"]["busy"] and lo["timing"]["withheld"]
    assert (tmp_path / "loaded" / "report.md").read_text().splitlines()[2].startswith("**The machine was busy")
    assert all("ratio_to_reference" not in v for s in lo["scenes"] for x in s["exponents"] for v in x["variants"])
    def processes(r):  # the most other processes (not the hypervisor's steal) took in one repeat
        return max(x["others_share"] - x["steal_share"] for info in r["timing"]["per_scene"].values()
                   for x in info["load_per_repeat"])
    assert processes(lo) - processes(q) > 0.2, (processes(lo), processes(q))
    assert pq.returncode in (0, 3)  # 3 only if this machine itself was busy: then it said so
