"""Where a suite run's wall time went, from the timeline ``PB_TEST_TIMELINE`` had it write
(``tests/conftest.py``: one line a test: worker, wall clock at its turn, past the turnstile and
at its end, CPU seconds with its waited-for children's, node id).

    T=$(mktemp); PB_TEST_TIMELINE=$T ./run test
    .venv/bin/python scripts/suite_timeline.py $T

Prints how long 0, 1, 2, ... workers were running a test, the seconds spent waiting at the
``alone`` turnstile, and per worker its modules in order with their spans and CPU seconds.
"""
from __future__ import annotations

import argparse
import collections
import sys


def read(path: str) -> list[tuple[str, float, float, float, float, str]]:
    """(worker, turn, start, end, cpu_s, node id) per test, times from the run's first turn."""
    rows = []
    with open(path) as f:
        for i, line in enumerate(f, 1):
            try:
                worker, turn, start, end, cpu, nodeid = line.split(None, 5)
                rows.append((worker, float(turn), float(start), float(end), float(cpu), nodeid.strip()))
            except ValueError:
                raise ValueError(f"line {i} is not a timeline's (worker, three times, CPU s, node id)") from None
    if not rows:
        raise ValueError("it holds no test")
    t0 = min(r[1] for r in rows)
    return [(w, a - t0, b - t0, c - t0, cpu, n) for w, a, b, c, cpu, n in rows]


def concurrency(rows, step: float = 0.5) -> dict[int, float]:
    """Seconds during which k workers were running a test (past the turnstile), per k."""
    end = max(r[3] for r in rows)
    out: dict[int, float] = collections.Counter()
    t = 0.0
    while t < end:
        out[sum(1 for r in rows if r[2] <= t < r[3])] += step
        t += step
    return dict(sorted(out.items()))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("timeline")
    p.add_argument("--min-span", type=float, default=10.0, help="list modules spanning at least this (s)")
    args = p.parse_args(argv)
    try:
        rows = read(args.timeline)
    except (OSError, ValueError) as e:  # one line, as every command of the project says it
        print(f"suite_timeline: {args.timeline}: {getattr(e, 'strerror', None) or e}", file=sys.stderr)
        return 2
    for k, s in concurrency(rows).items():
        print(f"{k} workers running a test: {s:.0f} s")
    print(f"waiting at the turnstile: {sum(r[2] - r[1] for r in rows):.0f} worker-s; "
          f"CPU of the tests and their waited-for children: {sum(r[4] for r in rows):.0f} s")
    by = collections.defaultdict(list)
    for r in rows:
        by[r[0]].append(r)
    for worker in sorted(by):
        mine = sorted(by[worker], key=lambda r: r[1])
        print(f"{worker}: ends at {mine[-1][3]:.0f} s, {sum(r[4] for r in mine):.0f} CPU-s")
        spans: dict[str, list[float]] = {}
        for _, turn, _, end, cpu, nodeid in mine:
            s = spans.setdefault(nodeid.split("::")[0], [turn, end, 0.0])
            s[1], s[2] = end, s[2] + cpu
        for module, (a, b, cpu) in spans.items():
            if b - a >= args.min_span:
                print(f"  {a:6.0f} {b:6.0f} {b - a:5.0f} s  {cpu:5.0f} CPU-s  {module}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except BrokenPipeError:  # read through head: what it wanted was printed
        sys.stdout = None
        sys.exit(0)
