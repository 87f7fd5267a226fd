"""The timing protocol every benchmark uses (``compare`` and ``bench-osl``), bpy-free.

One *measurement* of a variant is a timed render at ``LOW_SAMPLES`` and one at the scene's own
samples (after an untimed 1-sample warm-up in the first repeat: shader compilation, scene sync), each timed on the wall clock and on the process's CPU clock (user + system, all render
threads). From them:

* **per-sample cost** = (t_high − t_low) / (samples_high − samples_low): the shading work, free of
  the fixed cost every render pays (scene sync, film, writing), which otherwise pulls every
  ratio toward 1;
* **end-to-end** = t_high: what a user waits for at the scene's samples.

Variants are measured in interleaved repeats (order rotated each repeat). A ratio to the
reference is the geometric mean over repeats of the *paired* ratio (same repeat, so slow drift
of a shared machine cancels), with a 95 % Student-t interval on the logarithms. Repeats go on
until every interval's half-width is within ``TARGET_HALF_WIDTH`` of its ratio or the time
budget is spent. The clock (wall or CPU) whose intervals are narrower over the run is the
primary figure; both are reported.

Load: what *others* used of the machine while we timed is measured directly, as the machine's
busy CPU time (``/proc/stat``, the hypervisor's steal included) minus our own process's, over
the wall time × cores; the steal alone is recorded beside it.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, asdict
from pathlib import Path

import numpy as np

LOW_SAMPLES = 1
TARGET_HALF_WIDTH = 0.03  # relative half-width of a 95 % interval that ends the repeats
MIN_REPEATS = 3
MAX_REPEATS = 30  # adaptive repeats stop here whatever the budget
#: Others' share of the machine's CPU time above which a timed phase counts as taken under load
#: (one busy process on one of two cores is 0.5; a quiet machine here shows under 0.02).
BUSY_SHARE = 0.10
STATISTIC = "geometric mean of the paired per-repeat ratios, 95 % Student-t interval on their logarithms"
CLOCKS = ("wall", "cpu")
FIGURES = ("per_sample", "end_to_end")


@dataclass
class Measurement:
    """One variant once: the low- and high-sample renders on both clocks."""

    wall_low: float
    wall_high: float
    cpu_low: float
    cpu_high: float
    samples_low: int
    samples_high: int

    def value(self, figure: str, clock: str) -> float:
        lo, hi = getattr(self, f"{clock}_low"), getattr(self, f"{clock}_high")
        if figure == "end_to_end":
            return hi
        return (hi - lo) / max(1, self.samples_high - self.samples_low)

    def to_json(self) -> dict:
        return asdict(self)  # full precision: every ratio in a report can be recomputed from it

    @classmethod
    def from_json(cls, d: dict) -> "Measurement":
        return cls(**d)


def clocks() -> tuple[float, float]:
    """(wall, process CPU) now, in seconds."""
    return time.perf_counter(), time.process_time()


def measure(render, samples: int, set_samples, warm_up: bool = True) -> Measurement:
    """The protocol's renders: ``render()`` renders once; ``set_samples(n)`` sets the samples
    per pixel (restored to ``samples`` afterwards). ``warm_up`` adds the untimed first render
    (``run_repeats`` asks for it on the first repeat only: measured here, a material's first
    1-sample render after a switch is no slower than its next ones once it has rendered once in
    the process, 0.116-0.133 s against 0.116 s)."""
    low = min(LOW_SAMPLES, samples)
    try:
        if warm_up:
            set_samples(1)
            render()  # shader compilation and scene sync, untimed
        set_samples(low)
        w0, c0 = clocks()
        render()
        w1, c1 = clocks()
        set_samples(samples)
        render()
        w2, c2 = clocks()
    finally:
        set_samples(samples)
    return Measurement(w1 - w0, w2 - w1, c1 - c0, c2 - c1, low, samples)


def rotated(items: list, rep: int) -> list:
    """The run order for repeat ``rep``: rotated by a third of the list each repeat, so that
    over the repeats each part of the list runs early and late (drift cancels)."""
    if not items:
        return []
    k = (rep * max(1, len(items) // MIN_REPEATS)) % len(items)
    return items[k:] + items[:k]


#: Student's t, two-sided 95 %, by degrees of freedom (1..30); beyond, the normal 1.96 + 2.4/df.
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
         2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
         2.052, 2.048, 2.045, 2.042)


def t975(df: int) -> float:
    return _T975[df - 1] if df <= len(_T975) else 1.96 + 2.4 / df


def ratio_interval(values: list[float], reference: list[float]) -> dict | None:
    """The geometric mean of the paired ratios values[i] / reference[i] with its 95 % interval
    (Student's t on the logarithms: honest for the few repeats a benchmark can afford, where a
    bootstrap of three values is far too narrow). One repeat gives no interval (half-width inf)."""
    v, r = np.asarray(values, float), np.asarray(reference, float)
    n = min(len(v), len(r))
    v, r = v[:n], r[:n]
    ok = (r > 0) & (v > 0) & np.isfinite(v) & np.isfinite(r)
    logs = np.log(v[ok] / r[ok])
    if logs.size == 0:
        return None
    point = float(np.exp(logs.mean()))
    if logs.size == 1:
        return {"ratio": point, "low": point, "high": point, "half_width_rel": float("inf"), "repeats": 1}
    half = t975(logs.size - 1) * float(logs.std(ddof=1)) / np.sqrt(logs.size)
    low, high = point * float(np.exp(-half)), point * float(np.exp(half))
    return {"ratio": point, "low": low, "high": high, "half_width_rel": (high - low) / 2 / point,
            "repeats": int(logs.size)}


def ratios(measurements: dict[str, list[Measurement]], reference: str) -> dict[str, dict]:
    """Every figure x clock ratio of each variant to ``reference`` (paired by repeat)."""
    ref = measurements.get(reference, [])
    out = {}
    for name, ms in measurements.items():
        row = {}
        for fig in FIGURES:
            for clock in CLOCKS:
                row[f"{fig}_{clock}"] = ratio_interval([m.value(fig, clock) for m in ms],
                                                       [m.value(fig, clock) for m in ref])
        out[name] = row
    return out


def primary_clock(all_ratios: list[dict[str, dict]]) -> str:
    """The clock whose per-sample intervals are narrower (median relative half-width)."""
    widths = {c: [x[f"per_sample_{c}"]["half_width_rel"] for rs in all_ratios for x in rs.values()
                  if x.get(f"per_sample_{c}") and x[f"per_sample_{c}"]["repeats"] > 1
                  and x[f"per_sample_{c}"]["ratio"] != 1.0] for c in CLOCKS}
    med = {c: float(np.median(w)) if w else float("inf") for c, w in widths.items()}
    return min(CLOCKS, key=lambda c: (med[c], CLOCKS.index(c)))


def converged(rs: dict[str, dict], target: float = TARGET_HALF_WIDTH) -> list[str]:
    """The variants whose per-sample interval (on either clock) is not yet within ``target``."""
    left = []
    for name, row in rs.items():
        widths = [row[f"per_sample_{c}"]["half_width_rel"] for c in CLOCKS if row.get(f"per_sample_{c}")]
        if not widths or min(widths) > target:
            left.append(name)
    return left


def faster(a: dict, b: dict) -> bool:
    """Whether interval ``a`` is faster than ``b`` beyond doubt (a's top below b's bottom)."""
    return a["high"] < b["low"]


def pareto_front(points: list[tuple[dict, float]]) -> list[bool]:
    """The Pareto front of (ratio interval, error) points, counting a point as faster only
    when its interval says so: b dominates a when b is no worse in error and faster beyond
    doubt, or lower in error and not slower beyond doubt."""
    flags = []
    for i, (ta, ea) in enumerate(points):
        dominated = any((eb <= ea and faster(tb, ta)) or (eb < ea and not faster(ta, tb))
                        for j, (tb, eb) in enumerate(points) if j != i)
        flags.append(not dominated)
    return flags


# ---------------------------------------------------------------------------------------
# Load


def _busy_jiffies() -> tuple[int, int] | None:
    """(busy, steal) jiffies of the whole machine, or None off Linux. Busy counts steal: time
    the hypervisor gave to other machines is time our render did not get either."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    except (OSError, IndexError):
        return None
    v = [int(x) for x in fields] + [0] * 8
    idle = v[3] + v[4]  # idle + iowait
    return sum(v[:8]) - idle, v[7]


def loadavg() -> list[float] | None:
    try:
        return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]
    except (OSError, ValueError):
        return None


class LoadMeter:
    """What others (processes, hypervisor steal) used of the machine between ``start`` and ``stop``."""

    def __init__(self):
        self.ticks = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        self.cores = os.cpu_count() or 1
        self.start()

    def start(self) -> None:
        self.t0, self.c0, self.j0 = time.perf_counter(), time.process_time(), _busy_jiffies()
        self.load_before = loadavg()

    def stop(self) -> dict:
        wall, own = time.perf_counter() - self.t0, time.process_time() - self.c0
        j1 = _busy_jiffies()
        rec = {"wall_s": round(wall, 3), "own_cpu_s": round(own, 3), "cores": self.cores,
               "loadavg_before": self.load_before, "loadavg_after": loadavg()}
        if self.j0 is not None and j1 is not None and wall > 0:
            machine = (j1[0] - self.j0[0]) / self.ticks
            others = max(0.0, machine - own)
            steal = (j1[1] - self.j0[1]) / self.ticks
            rec.update({"machine_cpu_s": round(machine, 3), "others_cpu_s": round(others, 3),
                        "others_share": round(others / (wall * self.cores), 4),
                        "steal_share": round(steal / (wall * self.cores), 4)})
        return rec


def busy(records: list[dict]) -> dict:
    """Summary of load records: the largest share others took, and whether it counts as busy."""
    shares = [r["others_share"] for r in records if r.get("others_share") is not None]
    worst = max(shares) if shares else None
    steal = [r["steal_share"] for r in records if r.get("steal_share") is not None]
    return {"others_share_max": worst, "steal_share_max": max(steal) if steal else None,
            "threshold": BUSY_SHARE, "busy": bool(worst is not None and worst > BUSY_SHARE),
            "measured": bool(shares)}


# ---------------------------------------------------------------------------------------
# The repeat loop


def run_repeats(keys: list[str], measure_one, reference_of, *, budget_s: float | None = None,
                repeats: int | None = None, on_step=None) -> tuple[dict[str, list[Measurement]], dict]:
    """Measure every key in interleaved repeats; returns the measurements and what happened.

    ``measure_one(key, warm_up)`` returns a Measurement (an exception marks the key failed,
    recorded, and it is skipped from then on; ``warm_up`` is true on the first repeat); ``reference_of(key)`` names the key it is a ratio to.
    With ``repeats`` the count is fixed; otherwise at least ``MIN_REPEATS``, then on until
    every ratio's interval is within ``TARGET_HALF_WIDTH`` or another repeat would overrun
    ``budget_s``. ``on_step()`` is called after each render triple.
    """
    ms: dict[str, list[Measurement]] = {k: [] for k in keys}
    failed: dict[str, str] = {}
    meter = LoadMeter()
    per_repeat: list[dict] = []
    t0 = time.perf_counter()
    rep, stopped, left = 0, "", list(keys)
    while True:
        meter.start()
        for key in rotated(keys, rep):
            if key not in failed:
                try:
                    ms[key].append(measure_one(key, rep == 0))
                except Exception as ex:  # noqa: BLE001 - one variant's failure is a result
                    failed[key] = f"{type(ex).__name__}: {ex}"
            if on_step:
                on_step()
        per_repeat.append(meter.stop())
        rep += 1
        elapsed = time.perf_counter() - t0
        left = _unconverged(ms, failed, reference_of)
        if repeats is not None:
            if rep >= repeats:
                stopped = "fixed repeats"
                break
            continue
        if rep < MIN_REPEATS:
            continue
        if not left:
            stopped = "converged"
            break
        if budget_s is not None and elapsed + elapsed / rep > budget_s:
            stopped = "time budget"
            break
        if rep >= MAX_REPEATS:
            stopped = "max repeats"
            break
    info = {"repeats": rep, "stopped": stopped, "unconverged": left, "failed": failed,
            "seconds": round(time.perf_counter() - t0, 2), "load_per_repeat": per_repeat,
            "load": busy(per_repeat), "target_half_width": TARGET_HALF_WIDTH}
    return ms, info


def _unconverged(ms, failed, reference_of) -> list[str]:
    groups: dict[str, dict[str, list[Measurement]]] = {}
    for k, v in ms.items():
        if k not in failed:
            groups.setdefault(reference_of(k), {})[k] = v
    left = []
    for ref, group in groups.items():
        if ref in failed or ref not in ms:
            continue
        group = dict(group, **{ref: ms[ref]})
        left += [k for k in converged(ratios(group, ref)) if k != ref]
    return left
