"""The timing protocol (harness.timing): per-sample cost as a fitted slope that is never
undefined, bracketed pairs that cancel drift, pooled intervals, the interval-aware Pareto front,
racing, the steadier clock, and load measured from outside our process."""
import json
import subprocess
import sys
import time

import numpy as np
import pytest
from scipy import stats

from conftest import NEWEST, ROOT

pytestmark = pytest.mark.skipif(not NEWEST, reason="the timing protocol and its load meter are version-independent: "
                                                   "the newest Blender only")
from perturbed_brdf.harness import timing


def _sweep(fixed, per_sample, samples=16, noise=0.0, rng=None, cpu_scale=1.0, drift=1.0):
    counts = timing.sample_counts(samples)
    e = rng.normal(0, noise, len(counts)) if rng is not None else np.zeros(len(counts))
    wall = [drift * (fixed + per_sample * k) * (1 + x) for k, x in zip(counts, e)]
    return timing.Sweep(counts, wall, [w * cpu_scale for w in wall], samples)


def _bracket(ref_sweeps, var_sweeps):
    """Pairs as run_pairs makes them: R V R V R ... (variant i between reference i and i + 1)."""
    for i, v in enumerate(var_sweeps):
        v.before, v.after = i, i + 1
    return {"ref": ref_sweeps, "var": var_sweeps}


def test_sample_counts_span_at_least_three_points_and_hold_the_scene_samples():
    for s in (1, 2, 4, 16, 64):
        c = timing.sample_counts(s)
        assert len(c) >= 3 and c[0] == 1 and s in c and max(c) >= timing.MIN_HIGH_SAMPLES
    assert timing.sample_counts(16) == [1, 2, 16] and timing.sample_counts(4) == [1, 4, 16]


def test_per_sample_cost_is_the_fitted_slope_free_of_the_fixed_cost():
    # 0.07 s fixed per render, shading 0.8x classic's per sample
    ms = _bracket([_sweep(0.07, 0.01) for _ in range(4)], [_sweep(0.07, 0.008) for _ in range(3)])
    rs = timing.ratios(ms, "ref")["var"]
    assert rs["per_sample_wall"]["ratio"] == pytest.approx(0.8, abs=1e-12)
    e2e = (0.07 + 16 * 0.008) / (0.07 + 16 * 0.01)
    assert rs["end_to_end_wall"]["ratio"] == pytest.approx(e2e, abs=1e-12) and e2e > 0.85
    # the slope and its standard error against numpy's own least squares
    rng = np.random.default_rng(0)
    s = _sweep(0.07, 0.01, noise=0.05, rng=rng)
    (slope, icpt), cov = np.polyfit(s.counts, s.wall, 1, cov="unscaled")
    resid = np.asarray(s.wall) - (slope * np.asarray(s.counts) + icpt)
    se = np.sqrt(cov[0, 0] * resid @ resid / (len(s.counts) - 2))
    assert s.slope("wall") == pytest.approx((slope, se), rel=1e-9)


def test_a_slope_that_is_not_positive_is_swept_again_never_dropped():
    flat = timing.Sweep([1, 8, 16], [0.2, 0.19, 0.18], [0.2, 0.19, 0.18], 16)  # noise beat the shading
    assert not flat.resolved()
    script = {"ref": [], "var": [flat, flat]}

    def measure(key, warm_up):
        return script[key].pop(0) if script[key] else _sweep(0.07, 0.01 if key == "ref" else 0.009)
    ms, info = timing.run_pairs(["ref", "var"], measure, lambda k: "ref", pairs=2)
    assert info["resweeps"] == 2 and len(ms["var"]) == 2 and all(s.resolved() for s in ms["var"])
    assert ms["var"][0].tries == 3 and not info["failed"]
    # never resolved: the variant fails with a reason, the run goes on
    ms, info = timing.run_pairs(["ref", "var"], lambda k, w: flat if k == "var" else _sweep(0.07, 0.01),
                                lambda k: "ref", pairs=2)
    assert "not positive" in info["failed"]["var"] and ms["var"] == []


def test_intervals_cover_the_truth_and_shrink_with_pairs():
    rng = np.random.default_rng(1)
    truths = {"ref": 1.0, **{f"v{j}": t for j, t in enumerate((0.8, 0.9, 1.1, 1.2, 1.3, 1.5))}}

    def measure(key, warm_up):  # 4 % noise on every render, as measured on this machine's quiet runs
        return _sweep(0.07, 0.01 * truths[key], noise=0.04, rng=rng)
    hits, widths = {2: 0, 8: 0}, {}
    for n in (2, 8):
        for trial in range(60):
            ms, _ = timing.run_pairs(list(truths), measure, lambda k: "ref", pairs=n)
            iv = timing.ratios(ms, "ref")["v0"]["per_sample_wall"]
            assert iv["low"] <= iv["ratio"] <= iv["high"] and iv["pairs"] == n and iv["pooled_df"] == 6 * (n - 1)
            widths.setdefault(n, []).append(iv["half_width_rel"])
            hits[n] += iv["low"] <= 0.8 <= iv["high"]
    assert np.median(widths[8]) < 0.6 * np.median(widths[2])
    assert hits[2] >= 51 and hits[8] >= 51  # of 60 each: 95 % intervals, even from two pairs


def test_the_pooled_interval_is_students_t_on_the_logs_recomputed():
    rng = np.random.default_rng(5)
    logs = {"a": list(rng.normal(0, 0.05, 3)), "b": list(rng.normal(0.1, 0.05, 5))}
    out = timing.pooled_intervals(logs)
    ss = sum(((np.asarray(v) - np.mean(v)) ** 2).sum() for v in logs.values())
    sd = np.sqrt(ss / 6)
    half = stats.t.ppf(0.975, 6) * sd / np.sqrt(5)
    assert out["b"]["low"] == pytest.approx(np.exp(np.mean(logs["b"]) - half), rel=2e-3)
    assert out["b"]["pooled_df"] == 6


def test_bracketing_cancels_a_drift_that_is_linear_over_a_pair():
    # the machine slows by 5 % a sweep, steadily (a warming CPU, a neighbour ramping up)
    drift = [1.0 + 0.05 * i for i in range(11)]
    ref = [_sweep(0.07, 0.01, drift=drift[2 * i]) for i in range(6)]
    var = [_sweep(0.07, 0.009, drift=drift[2 * i + 1]) for i in range(5)]
    iv = timing.ratios(_bracket(ref, var), "ref")["var"]["per_sample_wall"]
    assert iv["ratio"] == pytest.approx(0.9, rel=1e-12) and iv["high"] - iv["low"] < 1e-9
    # the same sweeps paired with the reference sweep before them alone are off and spread
    alone = [v.value("per_sample", "wall") / ref[i].value("per_sample", "wall") for i, v in enumerate(var)]
    assert min(alone) > 0.9 * 1.03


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


def test_racing_spends_pairs_on_the_front_and_its_contenders_only():
    iv = lambda r, w: {"ratio": r, "low": r * (1 - w), "high": r * (1 + w), "half_width_rel": w}  # noqa: E731
    ivs = {"front": iv(1.0, 0.1), "contender": iv(0.95, 0.1),  # faster by its point, worse: could get on
           "slow": iv(1.5, 0.1),  # worse and slower beyond doubt: settled off the front
           "beaten": iv(1.05, 0.1),  # worse than front and slower by its point: stays off
           "settled": iv(0.6, 0.01)}  # on the front and already within the target
    err = {"front": 0.1, "contender": 0.2, "slow": 0.3, "beaten": 0.3, "settled": 0.9}
    assert timing.undecided(ivs, err) == {"front": 0, "contender": 1}  # the front first
    # the cheapest identical and whoever overlaps it are open too
    assert timing.undecided(ivs, err, identical={"slow", "beaten"}) == {"front": 0, "contender": 1, "beaten": 1}


def test_the_steadier_clock_is_primary():
    rng = np.random.default_rng(2)
    ref, var = [], []
    for i in range(6):
        for out, ps in ((ref, 0.01), (var, 0.008)):
            s = _sweep(0.07, ps)  # CPU steady, wall noisy
            s.wall = [w + abs(x) for w, x in zip(s.wall, rng.normal(0, 0.01, 3))]
            out.append(s)
    assert timing.primary_clock([timing.ratios(_bracket(ref, var[:5]), "ref")]) == "cpu"


def test_the_pair_loop_races_stops_and_records_what_happened():
    rng = np.random.default_rng(3)
    cost = {"ref": 0.01, "front": 0.009, "slow": 0.02, "noisy": 0.012}
    noise = {"ref": 0.01, "front": 0.01, "slow": 0.01, "noisy": 0.2}
    counts = {k: 0 for k in cost}

    def measure(key, warm_up):
        counts[key] += 1
        time.sleep(0.002)
        return _sweep(0.07, cost[key], noise=noise[key], rng=rng)
    errors = timing.Errors({"20": {"front": 0.1, "slow": 0.3}})
    ms, info = timing.run_pairs(["ref", "front", "slow"], measure, lambda k: "ref", budget_s=60, errors=errors)
    assert info["stopped"] == "decided" and info["undecided"] == []
    assert info["pairs"]["slow"] == timing.MIN_PAIRS < info["pairs"]["front"]  # slow: off the front at once
    # each variant sweep sits between two reference sweeps taken just before and after it
    for s in ms["front"]:
        assert s.after == s.before + 1 and s.after < len(ms["ref"])
    ms, info = timing.run_pairs(["ref", "noisy"], measure, lambda k: "ref", budget_s=0.01)
    assert info["stopped"] == "time budget" and info["undecided"] == ["noisy"]
    assert info["pairs"]["noisy"] == timing.MIN_PAIRS  # never fewer, however small the budget
    ms, info = timing.run_pairs(["ref", "noisy"], measure, lambda k: "ref", pairs=5)
    assert info["pairs"]["noisy"] == 5 == len(ms["noisy"]) and info["stopped"] == "fixed pairs"
    assert len(ms["ref"]) == 2 * 5  # each round opens with its own reference sweep

    flags = []

    def spy(key, warm_up):
        flags.append((key, warm_up))
        return measure(key, warm_up)
    timing.run_pairs(["ref", "front"], spy, lambda k: "ref", pairs=2)
    assert [f for f in flags if f[1]] == [("ref", True), ("front", True)]  # a warm-up on first use only

    def broken(key, warm_up):
        if key == "bad":
            raise RuntimeError("no shader")
        return measure(key, warm_up)
    ms, info = timing.run_pairs(["ref", "bad"], broken, lambda k: "ref", pairs=2)
    assert info["failed"] == {"bad": "RuntimeError: no shader"} and ms["bad"] == []


def test_the_timed_budget_is_split_by_what_a_scenes_renders_cost():
    from perturbed_brdf.jobs.runner import budget_split
    q = {"disk": {"20/classic": {"render_s": 1.0}, "20/exact/map": {"render_s": 1.0}, "20/native": {"render_s": 9.0},
                  "200/classic": {"render_s": 5.0}, "_footprint": {}},
         "sphere": {"50/classic": {"render_s": 3.0}, "50/exact/map": {"render_s": 3.0}}}
    exps = {"disk": [20.0, 200.0], "sphere": [50.0]}
    # the first exponent's rows only (timing runs there), native not timed: costs 2 and 6
    assert budget_split(80.0, q, exps) == pytest.approx({"disk": 20.0, "sphere": 60.0})
    q["sphere"]["50/classic"].pop("render_s")  # a cost unknown: shares by what is known ...
    assert budget_split(80.0, q, exps) == pytest.approx({"disk": 32.0, "sphere": 48.0})
    q["sphere"] = {"50/classic": {"status": "error"}}  # ... and none known: equal shares
    assert budget_split(80.0, q, exps) == pytest.approx({"disk": 40.0, "sphere": 40.0})


def test_a_hard_budget_begins_no_pair_past_it_and_says_so():
    """--quick in EEVEE: the budget is a hard limit, the minimum pairs included; without it
    every variant gets its two pairs whatever the budget."""
    rng = np.random.default_rng(7)
    keys = ["ref", *(f"v{i}" for i in range(6))]

    def measure(key, warm_up):
        time.sleep(0.02)  # a sweep's cost, on the clock the race reads
        return _sweep(0.07, 0.01, noise=0.02, rng=rng)
    ms, info = timing.run_pairs(keys, measure, lambda k: "ref", budget_s=0.2, hard_budget=True)
    assert info["stopped"] == "hard time budget" and info["hard_budget"]
    hard_s = info["seconds"]
    assert hard_s <= 0.2 + 0.15  # at most the pair under way, with room for a busy machine's sleep
    assert min(info["pairs"].values()) < timing.MIN_PAIRS  # it cut into the minimum
    ms, info = timing.run_pairs(keys, measure, lambda k: "ref", budget_s=0.2)
    assert min(info["pairs"].values()) >= timing.MIN_PAIRS and not info["hard_budget"]
    assert info["seconds"] > 0.2 + 0.15  # two pairs each cost more than the budget: the contrast is real


BUSY = "import time\nt = time.time() + 120\nwhile time.time() < t:\n    pass\n"


@pytest.mark.alone  # measures the machine's load: no other test beside it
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


@pytest.mark.alone  # measures the machine's load: no other test beside it
def test_the_protocol_under_load_flags_the_run(tmp_path):
    """A reduced comparison timed quietly and beside a busy process on one core: the loaded
    run's report says so (first line, JSON, --strict exit 3), and the quiet one's load record
    is clearly lower. (Whether the intervals still contain the quiet ratios is reported in the
    issue note, measured: it is not what the protocol promises.)"""
    cmd = [sys.executable, "-m", "perturbed_brdf.cli", "compare", "--quick", "--scene", "disk", "--methods", "exact",
           "--sines", "exact", "--variants", "exact/map", "--repeats", "1", "--jobs", "1",
           "--truth-samples", "0"]  # no truth: the load is what is judged, and this test runs alone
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
    def processes(r):  # the most other processes (not the hypervisor's steal) took in one round
        return max(x["others_share"] - x["steal_share"] for info in r["timing"]["per_scene"].values()
                   for x in info["load_per_round"])
    assert processes(lo) - processes(q) > 0.2, (processes(lo), processes(q))
    assert pq.returncode in (0, 3)  # 3 only if this machine itself was busy: then it said so


@pytest.mark.alone  # measures the machine's load: no other test beside it
def test_an_alone_test_waits_for_a_process_still_ending_from_the_test_before():
    """The turnstile's wait (``suite_plan.wait_until_quiet``): a process that spins for 2 s more
    (as a cancelled batch's workers end after the batch) holds it until it ends, and no longer."""
    import suite_plan
    spinner = subprocess.Popen([sys.executable, "-c", "import time\nt = time.time() + 2\nwhile time.time() < t: pass"])
    try:
        time.sleep(0.3)
        t0 = time.monotonic()
        last = suite_plan.wait_until_quiet(wait_s=20.0)
        waited = time.monotonic() - t0
    finally:
        spinner.kill()
        spinner.wait()
    assert 1.0 < waited < 10.0 and last <= suite_plan.QUIET_SHARE, (waited, last)
