"""Decisions that rest on measured time, made by intervals (no bpy): a variant is cheaper than
another only when the intervals say so, and a tie goes to the choice that changes least.

Each comparison in one decision is made at the family-wise level ``FAMILY_ALPHA`` (Bonferroni
over the comparisons the decision makes), so that where the true costs are equal the answer is
the tie's in all but ``FAMILY_ALPHA`` of runs, whatever the number of variants. The intervals
come from ``harness.timing.pooled_intervals`` (95 %, Student's t on the pooled degrees of
freedom); ``decision_interval`` rescales one to the decision's level.
"""
from __future__ import annotations

import math

from .timing import t975

#: The chance, where every cost is equal, that a decision names a cheaper variant all the same.
FAMILY_ALPHA = 0.01


def t_quantile(p: float, df: int) -> float:
    """Student's t quantile (scipy's), inf without degrees of freedom."""
    if not df or df <= 0:
        return math.inf
    from scipy import stats
    return float(stats.t.ppf(p, df))


def decision_interval(iv: dict | None, comparisons: int) -> dict | None:
    """``iv`` (a 95 % interval of a ratio to the reference) widened to one-sided
    ``FAMILY_ALPHA / comparisons``: {"ratio", "low", "high"}, or None without an interval."""
    if not iv or not math.isfinite(iv.get("half_width_rel", math.inf)) or iv.get("ratio") is None:
        return None
    df = int(iv.get("pooled_df") or 0)
    if df <= 0:
        return None
    se = math.log(iv["high"] / iv["ratio"]) / t975(df)
    half = t_quantile(1 - FAMILY_ALPHA / max(1, comparisons), df) * se
    return {"ratio": iv["ratio"], "low": iv["ratio"] * math.exp(-half), "high": iv["ratio"] * math.exp(half)}


def cheaper(a: dict | None, b: dict | None) -> bool:
    """``a`` cheaper than ``b`` beyond doubt: a's top below b's bottom (None: no decision)."""
    return bool(a and b) and a["high"] < b["low"]


REFERENCE = {"ratio": 1.0, "low": 1.0, "high": 1.0}


def cheapest(candidates: list[str], intervals: dict[str, dict | None], *, reference: str | None = None,
             instructions: dict[str, float] | None = None) -> tuple[str | None, str]:
    """The cheapest of ``candidates`` by intervals, and the rule that decided it.

    With ``reference`` (whose ratio is 1 exactly), a candidate must be cheaper than it beyond
    doubt, else the reference is the answer (the tie's: the choice that changes least). Among
    those left, one that no other beats beyond doubt; where several are tied, the fewest
    executed ``instructions`` per sample where they were counted, else the first in
    ``candidates``' order."""
    k = max(1, len(candidates) + (1 if reference else 0) - 1)
    dec = {c: decision_interval(intervals.get(c), k) for c in candidates}
    pool = [c for c in candidates if dec[c] is not None]
    if reference is not None:
        pool = [c for c in pool if cheaper(dec[c], REFERENCE)]
        if not pool:
            return reference, "tie: no variant is cheaper than classic beyond doubt, so classic (the least change)"
    if not pool:
        return (candidates[0] if candidates else None), "tie: no interval to decide by, the first in the plan's order"
    unbeaten = [c for c in pool if not any(cheaper(dec[o], dec[c]) for o in pool if o != c)]
    if len(unbeaten) == 1:
        return unbeaten[0], ("cheaper than classic beyond doubt, and no other is cheaper beyond doubt"
                             if reference else "cheaper beyond doubt than the others")
    counted = {c: instructions[c] for c in unbeaten if instructions and instructions.get(c)}
    if len(counted) == len(unbeaten):
        return min(unbeaten, key=lambda c: counted[c]), (f"tie of {len(unbeaten)} within their intervals: "
                                                           "the fewest instructions per sample")
    return unbeaten[0], f"tie of {len(unbeaten)} within their intervals: the first in the plan's order"


def same_cost_within(intervals: list[dict | None]) -> float | None:
    """The widest relative half-width of these intervals (the '±X %' a tie is within)."""
    ws = [iv["half_width_rel"] for iv in intervals if iv and math.isfinite(iv.get("half_width_rel", math.inf))]
    return max(ws) if ws else None
