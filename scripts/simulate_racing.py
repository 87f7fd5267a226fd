"""Racing simulated on a report's own ratios and errors: how wide the Pareto front's intervals
come out for a cadence of the contenders (``harness.timing.CONTENDER_EVERY``), with white
log-normal noise on each sweep's per-sample cost and a fake clock (nothing is rendered).

    .venv/bin/python scripts/simulate_racing.py out/results.json --sigma 0.09 --sweeps 133 --cadences 2 4 8

``--sigma``: the per-sweep noise of the slope (a pair's log ratio then spreads about 1.22 x it;
the real runs' pairs spread 11-13 %); ``--sweeps``: the sweeps a scene's budget buys (a default
report here times about 400 over three scenes). Prints, per cadence, the median over ``--runs``
seeded runs of the front's median half-width, and of its widest.
"""
import argparse
import json
import statistics
import sys

import numpy as np

from perturbed_brdf.harness import timing

FIXED_S, PER_SAMPLE_S, COUNTS = 0.07, 0.01, [1, 2, 16]  # a sweep of the reference: about 0.4 s


class _Clock:
    """Stands in for the ``time`` module inside ``harness.timing``: advanced by each sweep."""
    t = 0.0

    def perf_counter(self):
        return self.t

    process_time = perf_counter


def _scene(s: dict):
    xs = s["exponents"]
    ratio = {v["name"]: v["ratio_to_reference"] for v in xs[0]["variants"] if v.get("ratio_to_reference")}
    errors = timing.Errors({str(x["exponent"]): {v["name"]: v["rmse"] for v in x["variants"] if v["name"] in ratio}
                            for x in xs})
    return ratio, errors


def front_widths(s: dict, sigma: float, budget_s: float, seed: int) -> list[float]:
    """One simulated race of scene ``s``: its front members' half-widths over every exponent."""
    ratio, errors = _scene(s)
    clock, rng = _Clock(), np.random.default_rng(seed)
    timing.time = clock

    def measure(key, warm_up):
        c = PER_SAMPLE_S * (1.0 if key == "ref" else ratio[key]) * float(np.exp(rng.normal(0, sigma)))
        wall = [FIXED_S + n * c for n in COUNTS]
        clock.t += sum(wall)
        return timing.Sweep(COUNTS, wall, list(wall), COUNTS[-1])
    ms, _ = timing.run_pairs(["ref", *ratio], measure, lambda k: "ref", budget_s=budget_s, errors=errors)
    ivs = timing.ratios(ms, "ref")
    widths = {}
    for err in errors.error.values():
        ks = [k for k in ratio if ivs[k].get("per_sample_cpu")]
        for k, on in zip(ks, timing.pareto_front([(ivs[k]["per_sample_cpu"], err[k]) for k in ks])):
            if on:
                widths[k] = ivs[k]["per_sample_cpu"]["half_width_rel"]
    return list(widths.values())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", help="a compare report's results.json")
    ap.add_argument("--sigma", type=float, default=0.09)
    ap.add_argument("--sweeps", type=int, default=133, help="sweeps a scene's budget buys")
    ap.add_argument("--cadences", type=int, nargs="+", default=[2, 4, 8])
    ap.add_argument("--runs", type=int, default=20)
    a = ap.parse_args(argv)
    r = json.loads(open(a.results).read())
    budget_s = a.sweeps * (len(COUNTS) * FIXED_S + sum(COUNTS) * PER_SAMPLE_S)
    real_time, real_cadence = timing.time, timing.CONTENDER_EVERY
    try:
        for cadence in a.cadences:
            timing.CONTENDER_EVERY = cadence
            meds, widest = [], []
            for seed in range(a.runs):
                w = [x for s in r["scenes"] for x in front_widths(s, a.sigma, budget_s, seed)]
                meds.append(statistics.median(w))
                widest.append(max(w))
            print(f"contenders every {cadence} rounds: the front's median half-width ±{100 * statistics.median(meds):.1f} % "
                  f"(runs ±{100 * min(meds):.1f} to ±{100 * max(meds):.1f} %), its widest ±{100 * statistics.median(widest):.1f} %")
    finally:
        timing.time, timing.CONTENDER_EVERY = real_time, real_cadence
    return 0


if __name__ == "__main__":
    sys.exit(main())
