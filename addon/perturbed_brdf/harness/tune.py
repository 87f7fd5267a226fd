"""Auto-tune a scene: per material, the cheapest variant within an error budget (no bpy).

"Model only what a scene needs", measured on the scene it is for, on each material's own pixels
(``harness.attribution``) against classic, in one of two spaces:

- ``display`` (the default for a scene file): the image a person looks at, after the file's own
  view transform and look, in 8-bit levels; within the budget when 99 % of the material's pixels
  are at most the budget's levels off (``metrics.display_errors``' ``levels_p99``).
- ``linear``: the render's scene-linear values; within the budget when the PSNR (peak 1) is at
  least the budget in dB. A glossy highlight far above 1 dominates it, though the display clips it.

Of the variants within the budget, Of those, a variant replaces classic only when
its per-sample time interval says it is cheaper beyond doubt (``harness.decide``: family-wise,
so that equal costs keep classic in all but 1 % of runs); among several such, the one no other
beats beyond doubt, and a tie goes to the fewest instructions where counted, else the plan's
order. Every choice records the rule that decided it.
"""
from __future__ import annotations

import math

from . import decide

#: The linear budget's default: 40 dB, an RMSE of 1 % of display white on the material's pixels.
DEFAULT_BUDGET_DB = 40.0
#: The display budget's default, in 8-bit levels at the 99th percentile.
DEFAULT_BUDGET_LEVELS = 2.0
SPACES = ("display", "linear")
REFERENCE = "classic"


def default_budget(space: str) -> float:
    return DEFAULT_BUDGET_LEVELS if space == "display" else DEFAULT_BUDGET_DB


def budget_words(space: str, budget: float) -> str:
    """The budget as the report says it."""
    return (f"{budget:g} 8-bit levels (99 % of the pixels, as displayed)" if space == "display"
            else f"{budget:g} dB (linear PSNR)")


def _psnr(m: dict) -> float:
    """A material row's PSNR; identical (None with pixels) is +inf."""
    p = m.get("psnr_db")
    return math.inf if p is None else p


def within(row: dict, space: str, budget: float) -> bool:
    """Whether a material row (``attribution.per_material``) is within ``budget`` in ``space``."""
    if space == "display":
        return row.get("display", {}).get("levels_p99", math.inf) <= budget
    return _psnr(row) >= budget


def choose(per_material: dict[str, dict[str, dict]], intervals: dict[str, dict | None], budget: float,
           order: list[str], instructions: dict[str, float] | None = None, space: str = "linear") -> dict[str, dict]:
    """Material -> {"variant", "psnr_db", "levels_p99", "ratio", "interval", "why", "rule"}.
    ``per_material``: variant -> material -> ``attribution.per_material`` row; ``intervals``:
    variant -> its per-sample time ratio to classic with its 95 % interval
    (``timing.pooled_intervals``; None when not timed: never chosen over classic); ``order``:
    the variants in the plan's order; ``budget`` in ``space``'s unit (``budget_words``)."""
    words = budget_words(space, budget)
    materials = sorted({m for rows in per_material.values() for m in rows})
    ranked = [v for v in order if v in per_material] + [v for v in per_material if v not in order]
    out = {}
    for mat in materials:
        seen = {v: rows[mat] for v, rows in per_material.items() if mat in rows}
        if all(r.get("pixels", 0) == 0 for r in seen.values()):
            ok = [v for v in ranked if v in seen]
            what = "no pixel of it in view: nothing to measure"
        else:
            ok = [v for v in ranked if v in seen and within(seen[v], space, budget)]
            what = None
        pick, rule = decide.cheapest(ok, intervals, reference=REFERENCE, instructions=instructions)
        iv = intervals.get(pick) if pick != REFERENCE else None
        wide = decide.same_cost_within([intervals.get(v) for v in ok])
        row = {} if pick == REFERENCE or what else seen[pick]
        if what:
            why = f"{what}; {rule}"
        elif not ok:
            why = f"no variant within {words} on its pixels: the reference"
            rule = "no variant within the budget"
        elif pick == REFERENCE:
            why = (f"{len(ok)} variant(s) within {words}, none cheaper than classic beyond doubt"
                   + (f" (the same cost within ±{100 * wide:.0f} %)" if wide is not None else " (not timed)"))
        else:
            why = f"the cheapest of {len(ok)} variant(s) within {words}: {rule}"
        out[mat] = {"variant": pick, "psnr_db": row.get("psnr_db"),
                    "levels_p99": row.get("display", {}).get("levels_p99"),
                    "ratio": iv["ratio"] if iv else (1.0 if pick == REFERENCE else None),
                    "interval": [iv["low"], iv["high"]] if iv else None, "why": why, "rule": rule}
    return out
