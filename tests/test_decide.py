"""Answers that hold (harness.decide, harness.tune, the report's marks): timings drawn from known
true costs with this machine's spread (10 % a pair, pooled intervals as the protocol computes
them) give the same choice where the costs are equal, and find a variant that is truly 20 %
cheaper."""
import math

import numpy as np
import pytest

from perturbed_brdf.harness import decide, timing, tune

SPREAD = 0.10  # per pair, log scale: measured here (the note on issue 29)
DRAWS = 2000


def _intervals(true: dict[str, float], pairs: int, rng) -> dict[str, dict]:
    """Each variant's pooled 95 % interval of its ratio to classic from ``pairs`` noisy pairs."""
    logs = {k: list(math.log(c) + rng.normal(0, SPREAD, pairs)) for k, c in true.items()}
    return timing.pooled_intervals(logs)


def _tune(true, pairs, rng, budget_ok=("a", "b", "c")):
    per = {v: {"M": {"pixels": 100, "psnr_db": 50.0 if v in budget_ok else 20.0}} for v in true}
    return tune.choose(per, _intervals(true, pairs, rng), 40.0, ["classic", *true])["M"]["variant"]


@pytest.mark.parametrize("pairs", [2, 4, 8])
def test_equal_costs_keep_classic_in_all_but_one_percent_of_runs(pairs):
    rng = np.random.default_rng(1)
    picks = [_tune({"a": 1.0, "b": 1.0, "c": 1.0}, pairs, rng) for _ in range(DRAWS)]
    changed = sum(p != "classic" for p in picks) / DRAWS
    assert changed <= decide.FAMILY_ALPHA * 1.5, changed  # the family-wise level, with the draws' own noise


@pytest.mark.parametrize("pairs", [6, 8])
def test_a_variant_truly_twenty_percent_cheaper_is_found_in_95_percent_of_runs(pairs):
    rng = np.random.default_rng(2)
    picks = [_tune({"a": 1.0, "b": 0.8, "c": 1.0}, pairs, rng) for _ in range(DRAWS)]
    assert sum(p == "b" for p in picks) / DRAWS >= 0.95
    assert sum(p in ("a", "c") for p in picks) / DRAWS <= 0.01  # never the equal ones in its place


def test_two_cheaper_variants_of_equal_cost_tie_to_the_same_one_every_run():
    rng = np.random.default_rng(3)
    picks = [_tune({"a": 0.7, "b": 0.7, "c": 1.0}, 8, rng) for _ in range(DRAWS)]
    assert sum(p == "a" for p in picks) / DRAWS >= 0.98  # the plan's order breaks the tie ...
    per = {v: {"M": {"pixels": 100, "psnr_db": 50.0}} for v in "ab"}
    got = tune.choose(per, _intervals({"a": 0.7, "b": 0.7}, 8, np.random.default_rng(4)), 40.0,
                      ["classic", "a", "b"], instructions={"a": 2400.0, "b": 2100.0})["M"]
    assert got["variant"] == "b" and "fewest instructions" in got["rule"]  # ... or the instruction count


def test_the_power_check_a_point_estimate_rule_would_fail_the_stability_test():
    """The test has power: choosing by the point estimate, as before, changes the answer in about
    three runs of four where the costs are equal."""
    rng = np.random.default_rng(5)
    changed = 0
    for _ in range(DRAWS):
        iv = _intervals({"a": 1.0, "b": 1.0, "c": 1.0}, 4, rng)
        best = min(iv, key=lambda k: iv[k]["ratio"])
        changed += iv[best]["ratio"] < 1.0
    assert changed / DRAWS > 0.5


def test_every_choice_says_its_rule_and_a_tie_with_classic_says_how_close():
    per = {"a": {"M": {"pixels": 10, "psnr_db": 50.0}, "N": {"pixels": 10, "psnr_db": 20.0}, "H": {"pixels": 0}}}
    iv = {"a": {"ratio": 0.97, "low": 0.90, "high": 1.05, "half_width_rel": 0.075, "pooled_df": 10}}
    got = tune.choose(per, iv, 40.0, ["classic", "a"])
    assert got["M"]["variant"] == "classic" and "same cost within ±8 %" in got["M"]["why"]
    assert got["M"]["rule"].startswith("tie") and got["N"]["rule"] == "no variant within the budget"
    assert got["H"]["variant"] == "classic" and "no pixel" in got["H"]["why"]
    iv = {"a": {"ratio": 0.60, "low": 0.55, "high": 0.65, "half_width_rel": 0.08, "pooled_df": 10}}
    got = tune.choose(per, iv, 40.0, ["classic", "a"])
    assert got["M"]["variant"] == "a" and got["M"]["interval"] == [0.55, 0.65] and "beyond doubt" in got["M"]["rule"]
    assert tune.choose(per, {"a": None}, 40.0, ["classic", "a"])["M"]["variant"] == "classic"  # not timed


def test_the_t_quantile_agrees_with_the_protocols_table():
    for df in (1, 5, 10, 20, 30):
        assert decide.t_quantile(0.975, df) == pytest.approx(timing.t975(df), rel=2e-3)
    assert decide.t_quantile(0.975, 0) == math.inf
