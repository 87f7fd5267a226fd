"""The first Auto choice in a fresh process, as Create Material makes it on a click.

    .venv/bin/python scripts/bench_auto.py [--runs 5] [--exponent 50]

Each run is a new Python process that imports the core and times one ``choice.choose_sines``
(isotropic, n, the default budget): the pruned search that ships. Beside it, in the same kind of
process, the whole-grid search it replaced (``accuracy.worst_errors_full_grid``). Prints the
median and the worst of each, interleaved runs; the machine's load is printed first.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys

CODE = {"pruned": "from perturbed_brdf.core import choice\nt=time.perf_counter()\n"
                  "choice.choose_sines('isotropic', 'cos', {n}, 0.5 / 255)\n",
        "whole grid": "from perturbed_brdf.core import accuracy, sines\nt=time.perf_counter()\n"
                      "accuracy.worst_errors_full_grid(tuple(sines.SINE_NAMES), {n})\n"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--exponent", type=float, default=50.0)
    a = ap.parse_args()
    print(f"load average before: {open('/proc/loadavg').read().split()[:3]}")
    times: dict[str, list[float]] = {k: [] for k in CODE}
    for _ in range(a.runs):
        for name, code in CODE.items():
            src = "import time\n" + code.format(n=a.exponent) + "print(time.perf_counter() - t)"
            out = subprocess.run([sys.executable, "-c", src], capture_output=True, text=True, check=True).stdout
            times[name].append(float(out.split()[-1]))
    for name, ts in times.items():
        print(f"{name}: first call median {statistics.median(ts):.3f} s, worst {max(ts):.3f} s "
              f"({a.runs} fresh processes, n = {a.exponent:g})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
