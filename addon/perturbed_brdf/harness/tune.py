"""Auto-tune a scene: per material, the cheapest variant within a PSNR budget (no bpy).

"Model only what a scene needs", measured on the scene it is for: a variant is within the
budget on a material when its PSNR against classic on that material's own pixels
(``harness.attribution``) is at least the budget. Of those, a variant replaces classic only when
its per-sample time interval says it is cheaper beyond doubt (``harness.decide``: family-wise,
so that equal costs keep classic in all but 1 % of runs); among several such, the one no other
beats beyond doubt, and a tie goes to the fewest instructions where counted, else the plan's
order. Every choice records the rule that decided it.
"""
from __future__ import annotations

import math

from . import decide

#: The default budget: 40 dB, an RMSE of 1 % of display white on the material's pixels.
DEFAULT_BUDGET_DB = 40.0
REFERENCE = "classic"


def _psnr(m: dict) -> float:
    """A material row's PSNR; identical (None with pixels) is +inf."""
    p = m.get("psnr_db")
    return math.inf if p is None else p


def choose(per_material: dict[str, dict[str, dict]], intervals: dict[str, dict | None], budget_db: float,
           order: list[str], instructions: dict[str, float] | None = None) -> dict[str, dict]:
    """Material -> {"variant", "psnr_db", "ratio", "interval", "why", "rule"}. ``per_material``:
    variant -> material -> ``attribution.per_material`` row; ``intervals``: variant -> its
    per-sample time ratio to classic with its 95 % interval (``timing.pooled_intervals``; None
    when not timed: never chosen over classic); ``order``: the variants in the plan's order."""
    materials = sorted({m for rows in per_material.values() for m in rows})
    ranked = [v for v in order if v in per_material] + [v for v in per_material if v not in order]
    out = {}
    for mat in materials:
        seen = {v: rows[mat] for v, rows in per_material.items() if mat in rows}
        if all(r.get("pixels", 0) == 0 for r in seen.values()):
            within = [v for v in ranked if v in seen]
            what = "no pixel of it in view: nothing to measure"
        else:
            within = [v for v in ranked if v in seen and _psnr(seen[v]) >= budget_db]
            what = None
        pick, rule = decide.cheapest(within, intervals, reference=REFERENCE, instructions=instructions)
        iv = intervals.get(pick) if pick != REFERENCE else None
        wide = decide.same_cost_within([intervals.get(v) for v in within])
        p = None if pick == REFERENCE or what else seen[pick].get("psnr_db")
        if what:
            why = f"{what}; {rule}"
        elif not within:
            why = f"no variant within {budget_db:g} dB on its pixels: the reference"
            rule = "no variant within the budget"
        elif pick == REFERENCE:
            why = (f"{len(within)} variant(s) within {budget_db:g} dB, none cheaper than classic beyond doubt"
                   + (f" (the same cost within ±{100 * wide:.0f} %)" if wide is not None else " (not timed)"))
        else:
            why = f"the cheapest of {len(within)} variant(s) within {budget_db:g} dB: {rule}"
        out[mat] = {"variant": pick, "psnr_db": p, "ratio": iv["ratio"] if iv else (1.0 if pick == REFERENCE else None),
                    "interval": [iv["low"], iv["high"]] if iv else None, "why": why, "rule": rule}
    return out
