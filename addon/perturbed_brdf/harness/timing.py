"""The timing protocol every benchmark uses (``compare``, ``bench-osl``), bpy-free.

**A sweep** is one variant rendered at ``sample_counts(samples)``: three sample counts (1, 2 or
the scene's samples, and at least 16), each render timed on the wall clock and on the process's
CPU clock (user + system, all render threads). From it:

* **per-sample cost** = the slope of a least-squares line through (samples, seconds), with its
  standard error: the shading work, free of the fixed cost every render pays (scene sync, film,
  writing), which otherwise pulls every ratio toward 1. A slope that is not positive on either
  clock is swept again (``MAX_RESWEEPS`` times), never dropped; a fit over three counts cannot
  come out undefined the way a two-point difference did;
* **end-to-end** = the render at the scene's own samples: what a user waits for.

**A pair** is a variant's sweep between two sweeps of its reference, taken back to back
(R V R V' R ...: each reference sweep is shared by its neighbours). Its ratio is the variant's
figure over the mean of the two reference sweeps: a drift of the machine that is linear over
those few seconds cancels inside the pair, as in ABBA, at two sweeps a pair instead of four.

A ratio to the reference is the geometric mean of its pairs' ratios with a 95 % Student-t
interval on their logarithms, the variance *pooled* over the variants of the group (the noise is
the machine's, not the variant's: measured, the per-pair spread is alike for every variant), so
that two or three pairs already give an interval with many degrees of freedom.

**Racing**: after ``MIN_PAIRS`` each, more pairs go only to the variants whose place the report
decides (``undecided``, given the errors): the Pareto front's members every round; the
contenders that more pairs could put on it, and the cheapest-identical list, every second round;
until each is within ``TARGET_HALF_WIDTH`` or the time budget is spent. Without errors, to every
variant not yet within the target.

Load: what *others* used of the machine while we timed is measured directly, as the machine's
busy CPU time (``/proc/stat``, the hypervisor's steal included) minus our own process's, over
the wall time x cores; the steal alone is recorded beside it.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, asdict, field
from pathlib import Path

import numpy as np

#: A sweep's sample counts reach at least this high, so that the slope spans enough shading
#: work even where the scene itself takes few samples (``--quick``: 1, 4, 16).
MIN_HIGH_SAMPLES = 16
TARGET_HALF_WIDTH = 0.03  # relative half-width of a 95 % interval that settles a variant
MIN_PAIRS = 2  # per variant, before racing (with the pooled variance: many degrees of freedom)
MAX_PAIRS = 30  # per variant, whatever the budget
#: Racing's cadence for the contenders and the cheapest-identical list (priority 1): every this
#: many rounds; the front's members race every round (scripts/simulate_racing.py weighs it).
CONTENDER_EVERY = 2
MAX_RESWEEPS = 4  # sweeps again when a slope is not positive, then the variant fails
#: Others' share of the machine's CPU time above which a timed phase counts as taken under load
#: (one busy process on one of two cores is 0.5; a quiet machine here shows under 0.02).
BUSY_SHARE = 0.10
STATISTIC = ("geometric mean of the paired ratios (each variant sweep over the mean of the reference sweeps "
             "before and after it), 95 % Student-t interval on their logarithms, variance pooled over the "
             "variants of the group")
ORDER = "bracketed pairs: R V R V' R ..., each reference sweep shared by its neighbours"
CLOCKS = ("wall", "cpu")
FIGURES = ("per_sample", "end_to_end")


def sample_counts(samples: int) -> list[int]:
    """The counts of a sweep: 1, 2 and ``max(samples, MIN_HIGH_SAMPLES)``, with the scene's own
    ``samples`` in place of 2 where it lies between. Why 2 and not the middle: the noise of a
    render here is a share of its length (5-12 %), so the high render decides the slope; a cheap
    second point costs 0.08 s where a middle one costs 0.16 s, for the same precision."""
    high = max(samples, MIN_HIGH_SAMPLES)
    return sorted({1, samples if 1 < samples < high else 2, high})


def _fit(counts, times) -> tuple[float, float]:
    """(slope, its standard error) of the least-squares line through (counts, times)."""
    k, t = np.asarray(counts, float), np.asarray(times, float)
    kc = k - k.mean()
    sxx = float(kc @ kc)
    slope = float(kc @ (t - t.mean())) / sxx
    resid = t - t.mean() - slope * kc
    dof = len(k) - 2
    se = float(np.sqrt(resid @ resid / dof / sxx)) if dof > 0 else float("inf")
    return slope, se


@dataclass
class Sweep:
    """One variant once: its renders at ``counts`` on both clocks. ``before`` and ``after`` are
    the indexes of its reference's sweeps that bracket it (None for a reference's own)."""

    counts: list[int]
    wall: list[float]
    cpu: list[float]
    samples: int  # the scene's own: the end-to-end figure
    before: int | None = None
    after: int | None = None
    tries: int = 1  # sweeps it took to get a positive slope

    def slope(self, clock: str) -> tuple[float, float]:
        return _fit(self.counts, getattr(self, clock))

    def value(self, figure: str, clock: str) -> float:
        if figure == "end_to_end":
            return getattr(self, clock)[self.counts.index(self.samples)]
        return self.slope(clock)[0]

    def resolved(self) -> bool:
        """Whether the per-sample cost is positive on both clocks."""
        return all(self.slope(c)[0] > 0 for c in CLOCKS)

    def to_json(self) -> dict:
        return asdict(self)  # full precision: every ratio in a report can be recomputed from it

    @classmethod
    def from_json(cls, d: dict) -> "Sweep":
        return cls(**d)


def clocks() -> tuple[float, float]:
    """(wall, process CPU) now, in seconds."""
    return time.perf_counter(), time.process_time()


def sweep(render, samples: int, set_samples, warm_up: bool = False) -> Sweep:
    """The protocol's renders: ``render()`` renders once; ``set_samples(n)`` sets the samples
    per pixel (restored to ``samples`` afterwards). ``warm_up`` adds an untimed 1-sample render
    first (a material's first use: shader compilation; measured, its later first renders after a
    switch are no slower than the next ones)."""
    counts = sample_counts(samples)
    wall, cpu = [], []
    try:
        if warm_up:
            set_samples(1)
            render()
        for k in counts:
            set_samples(k)
            w0, c0 = clocks()
            render()
            w1, c1 = clocks()
            wall.append(w1 - w0)
            cpu.append(c1 - c0)
    finally:
        set_samples(samples)
    return Sweep(counts, wall, cpu, samples)


#: Student's t, two-sided 95 %, by degrees of freedom (1..30); beyond, the normal 1.96 + 2.4/df.
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
         2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
         2.052, 2.048, 2.045, 2.042)


def t975(df: int) -> float:
    return _T975[df - 1] if df <= len(_T975) else 1.96 + 2.4 / df


def pair_logs(sweeps: list[Sweep], reference: list[Sweep], figure: str, clock: str) -> list[float]:
    """log(variant / mean of its bracketing reference sweeps) of each of ``sweeps``' pairs."""
    out = []
    for s in sweeps:
        if s.before is None or s.after is None:
            continue
        v = s.value(figure, clock)
        r = 0.5 * (reference[s.before].value(figure, clock) + reference[s.after].value(figure, clock))
        if v > 0 and r > 0 and np.isfinite(v) and np.isfinite(r):
            out.append(float(np.log(v / r)))
    return out


def pooled_intervals(logs: dict[str, list[float]]) -> dict[str, dict | None]:
    """Each key's geometric-mean ratio with a 95 % interval, the variance pooled over the keys
    (Student's t with the pooled degrees of freedom). No pooled degree of freedom: half-width inf."""
    ss = sum(float(np.sum((np.asarray(v) - np.mean(v)) ** 2)) for v in logs.values() if len(v) > 1)
    df = sum(len(v) - 1 for v in logs.values() if len(v) > 1)
    sd = np.sqrt(ss / df) if df else float("inf")
    out = {}
    for k, v in logs.items():
        if not v:
            out[k] = None
            continue
        point = float(np.exp(np.mean(v)))
        own = float(np.std(v, ddof=1)) if len(v) > 1 else float("inf")
        half = t975(df) * sd / np.sqrt(len(v)) if df else float("inf")
        low, high = point * float(np.exp(-half)), point * float(np.exp(half))
        out[k] = {"ratio": point, "low": low, "high": high,
                  "half_width_rel": (high - low) / 2 / point if np.isfinite(half) else float("inf"),
                  "pairs": len(v), "pooled_df": int(df), "pooled_sd_log": float(sd), "own_sd_log": own}
    return out


def ratios(measurements: dict[str, list[Sweep]], reference: str) -> dict[str, dict]:
    """Every figure x clock ratio of each key to ``reference`` (its pairs, variance pooled over
    the keys given); the reference's own is 1 exactly."""
    ref = measurements.get(reference, [])
    out: dict[str, dict] = {k: {} for k in measurements}
    for fig in FIGURES:
        for clock in CLOCKS:
            logs = {k: pair_logs(v, ref, fig, clock) for k, v in measurements.items() if k != reference}
            for k, iv in pooled_intervals(logs).items():
                out[k][f"{fig}_{clock}"] = iv
            if reference in out:
                out[reference][f"{fig}_{clock}"] = ({"ratio": 1.0, "low": 1.0, "high": 1.0, "half_width_rel": 0.0,
                                                     "pairs": len(ref), "pooled_df": 0, "reference": True}
                                                    if ref else None)
    return out


def primary_clock(all_ratios: list[dict[str, dict]]) -> str:
    """The clock whose per-sample intervals are narrower (median relative half-width)."""
    widths = {c: [x[f"per_sample_{c}"]["half_width_rel"] for rs in all_ratios for x in rs.values()
                  if x.get(f"per_sample_{c}") and not x[f"per_sample_{c}"].get("reference")
                  and np.isfinite(x[f"per_sample_{c}"]["half_width_rel"])] for c in CLOCKS}
    med = {c: float(np.median(w)) if w else float("inf") for c, w in widths.items()}
    return min(CLOCKS, key=lambda c: (med[c], CLOCKS.index(c)))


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


def undecided(intervals: dict[str, dict], errors: dict[str, float], identical: set[str] = frozenset(),
              target: float = TARGET_HALF_WIDTH) -> dict[str, int]:
    """The keys whose interval is wider than ``target`` and whose place the report decides, each
    with its priority: 0 for the Pareto front's members (their intervals are what the report is
    read for); 1 for the *contenders*, off the front only because the intervals overlap, though
    faster by the point estimate than every key that dominates them (more pairs can put them
    on), and for the cheapest-identical list: the cheapest with those whose interval overlaps it."""
    iv = {k: x for k, x in intervals.items() if x and k in errors}
    keys = list(iv)
    front = dict(zip(keys, pareto_front([(iv[k], errors[k]) for k in keys])))

    def dominators(a):
        return [b for b in keys if b != a and ((errors[b] <= errors[a] and faster(iv[b], iv[a]))
                                               or (errors[b] < errors[a] and not faster(iv[a], iv[b])))]
    out = {k: 1 for k in keys}
    second = set()
    for a in keys:
        doms = dominators(a)
        if doms and not any(faster(iv[b], iv[a]) for b in doms) and all(iv[a]["ratio"] < iv[b]["ratio"] for b in doms):
            second.add(a)
    ident = [k for k in keys if k in identical]
    if ident:
        cheapest = min(ident, key=lambda k: iv[k]["ratio"])
        second |= {cheapest} | {k for k in ident if not faster(iv[cheapest], iv[k])}
    out = {k: 0 for k in keys if front[k]}
    out.update({k: 1 for k in second if k not in out})
    return {k: p for k, p in out.items() if iv[k]["half_width_rel"] > target}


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
# The pair loop


@dataclass
class Errors:
    """What racing needs to know of the variants: per question (e.g. an exponent), each key's
    error and the keys whose render equals the reference's in 8 bits."""

    error: dict[str, dict[str, float]] = field(default_factory=dict)  # question -> key -> error
    identical: dict[str, set[str]] = field(default_factory=dict)  # question -> keys


class Race:
    """The state of one timed race: every key's sweeps in bracketed pairs with its reference,
    the failed keys, the load per round and the resweeps (``run_pairs`` drives it)."""

    def __init__(self, keys: list[str], measure_one, reference_of, errors: Errors | None, on_step=None,
                 deadline_s: float | None = None):
        self.keys, self.measure_one, self.errors, self.on_step = keys, measure_one, errors, on_step
        #: a hard budget: no pair is begun that would end past it, the minimum pairs included
        self.deadline_s, self.exhausted = deadline_s, False
        self.ms: dict[str, list[Sweep]] = {k: [] for k in keys}
        self.failed: dict[str, str] = {}
        self.groups: dict[str, list[str]] = {}
        for k in keys:
            r = reference_of(k)
            if r not in self.ms:
                raise ValueError(f"{k}'s reference {r!r} is not measured")
            if r != k:
                self.groups.setdefault(r, []).append(k)
        self.meter, self.per_round, self.resweeps = LoadMeter(), [], 0
        self.t0 = time.perf_counter()

    def one(self, key) -> Sweep | None:
        """One resolved sweep of ``key`` (swept again while its slope is not positive), or None
        once it has failed (the failure is recorded)."""
        if key in self.failed:
            return None
        try:
            for tries in range(1, MAX_RESWEEPS + 2):
                s = self.measure_one(key, not self.ms[key] and tries == 1)
                if s.resolved():
                    s.tries = tries
                    return s
                self.resweeps += 1
            raise RuntimeError(f"per-sample cost not resolved: the slope was not positive in {tries} sweeps "
                               "(renders too short for the clocks; raise the samples or the resolution)")
        except Exception as ex:  # noqa: BLE001 - one variant's failure is a result
            self.failed[key] = f"{type(ex).__name__}: {ex}"
            return None
        finally:
            if self.on_step:
                self.on_step()

    def round(self, todo: dict[str, list[str]], rnd: int) -> None:
        """One round: per reference, R V R V' R ... over ``todo``'s variants, rotated by ``rnd``
        so that each variant runs early and late."""
        ms = self.ms
        self.meter.start()
        for ref, vs in todo.items():
            if ref in self.failed or not vs:
                continue
            s = self.one(ref)  # a round opens with its own reference sweep
            if s is None:
                continue
            ms[ref].append(s)
            k = rnd * max(1, len(vs) // 3) % len(vs)
            for key in vs[k:] + vs[:k]:
                if self.out_of_time():
                    self.exhausted = True
                    break
                s = self.one(key)
                r = self.one(ref)
                if r is None:
                    break
                ms[ref].append(r)
                if s is not None:
                    s.before, s.after = len(ms[ref]) - 2, len(ms[ref]) - 1
                    ms[key].append(s)
        self.per_round.append(self.meter.stop())

    def out_of_time(self) -> bool:
        """Whether a pair (two sweeps, at this race's pace) would end past the hard budget."""
        if self.deadline_s is None:
            return False
        elapsed = time.perf_counter() - self.t0
        return elapsed + 2 * elapsed / max(1, sum(len(v) for v in self.ms.values())) > self.deadline_s

    def intervals(self) -> dict[str, dict]:
        out = {}
        for ref, vs in self.groups.items():
            if ref in self.failed:
                continue
            rs = ratios({k: self.ms[k] for k in [ref, *vs] if k not in self.failed}, ref)
            out.update({k: rs[k] for k in vs if k in rs})
        return out

    def left(self, ivs) -> dict[str, int]:
        """The keys still racing, with their priority (``undecided``; with no errors, every key
        wider than the target)."""
        def width(k):
            return min((ivs[k][f"per_sample_{c}"] or {"half_width_rel": float("inf")})["half_width_rel"]
                       for c in CLOCKS)
        errors = self.errors
        if errors is None or not errors.error:
            out = {k: 0 for k in ivs if width(k) > TARGET_HALF_WIDTH}
        else:
            out = {}
            clock = primary_clock([ivs])  # the clock the report will rank by
            per = {k: ivs[k][f"per_sample_{clock}"] for k in ivs}
            for q, err in errors.error.items():
                for k, pr in undecided(per, err, errors.identical.get(q, set())).items():
                    out[k] = min(pr, out.get(k, pr))
            out.update({k: 0 for k in ivs if width(k) == float("inf")})  # no interval yet: never settled
        return {k: p for k, p in out.items() if len(self.ms[k]) < MAX_PAIRS}

    def todo(self, rnd: int, target_pairs: int, racing: dict[str, int]) -> dict[str, list[str]]:
        """The variants of round ``rnd``: all of them for the first ``target_pairs``, then the
        racing ones, priority 0 every round and 1 every ``CONTENDER_EVERY`` rounds."""
        if rnd < target_pairs:
            return {r: [k for k in vs if k not in self.failed] for r, vs in self.groups.items()}
        due = {k for k, pr in racing.items() if pr == 0 or (rnd - target_pairs) % CONTENDER_EVERY == 0}
        todo = {r: [k for k in vs if k in due] for r, vs in self.groups.items()}
        return {r: vs for r, vs in todo.items() if vs}

    def over_budget(self, budget_s: float | None, racing) -> bool:
        """Whether another round of ``racing`` would overrun the budget, at this race's pace."""
        if budget_s is None:
            return False
        elapsed = time.perf_counter() - self.t0
        per_sweep = elapsed / max(1, sum(len(v) for v in self.ms.values()))
        return elapsed + per_sweep * (2 * len(racing) + len(self.groups)) > budget_s


def run_pairs(keys: list[str], measure_one, reference_of, *, budget_s: float | None = None,
              pairs: int | None = None, errors: Errors | None = None, on_step=None,
              min_pairs: int = MIN_PAIRS, hard_budget: bool = False) -> tuple[dict[str, list[Sweep]], dict]:
    """Measure every key in bracketed pairs with its reference; returns the sweeps and what
    happened.

    ``measure_one(key, warm_up)`` returns a Sweep (an exception marks the key failed, recorded,
    and it is skipped from then on; ``warm_up`` is true on the key's first sweep);
    ``reference_of(key)`` names its reference (a key that is its own reference is one).
    With ``pairs`` every variant gets exactly that many; otherwise ``min_pairs``, then racing
    (``Race.left``) until none is left, ``MAX_PAIRS``, or another round would overrun
    ``budget_s``. ``hard_budget``: ``budget_s`` is a hard limit (``--quick`` in EEVEE, whose
    frames cost seconds): no pair begins that would end past it, so a variant may get fewer than
    ``min_pairs``, or none. ``on_step()`` follows each sweep.
    """
    race = Race(keys, measure_one, reference_of, errors, on_step,
                deadline_s=budget_s if hard_budget and pairs is None else None)
    rnd, stopped, racing = 0, "", {}
    target_pairs = pairs if pairs is not None else min_pairs
    while True:
        race.round(race.todo(rnd, target_pairs, racing), rnd)
        rnd += 1
        if race.exhausted:
            stopped = "hard time budget"
            break
        if pairs is not None:
            if rnd >= pairs:
                stopped = "fixed pairs"
                break
            continue
        if rnd < min_pairs:
            continue
        racing = race.left(race.intervals())
        if not racing:
            stopped = "decided"
            break
        if race.over_budget(budget_s, racing):
            stopped = "time budget"
            break
    ivs = race.intervals()
    info = {"rounds": rnd, "stopped": stopped, "undecided": sorted(race.left(ivs)) if pairs is None else [],
            "failed": race.failed, "resweeps": race.resweeps,
            "pairs": {k: len(race.ms[k]) for k in keys if k not in race.groups},
            "seconds": round(time.perf_counter() - race.t0, 2), "load_per_round": race.per_round,
            "load": busy(race.per_round), "target_half_width": TARGET_HALF_WIDTH, "order": ORDER,
            "min_pairs": min_pairs, "max_pairs": MAX_PAIRS, "hard_budget": race.deadline_s is not None,
            "budget_s": budget_s}
    return race.ms, info
