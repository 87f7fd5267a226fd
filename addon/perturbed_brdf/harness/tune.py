"""Auto-tune a scene: per material, the cheapest variant within a PSNR budget (no bpy).

"Model only what a scene needs", measured on the scene it is for: a variant is within the
budget on a material when its PSNR against classic on that material's own pixels
(``harness.attribution``) is at least the budget; of those, the one with the lowest per-sample
time ratio to classic (the whole scene's, measured by the timing protocol) is chosen. Classic
itself is always within the budget, so every material gets a choice.
"""
from __future__ import annotations

import math

#: The default budget: 40 dB, an RMSE of 1 % of display white on the material's pixels.
DEFAULT_BUDGET_DB = 40.0
REFERENCE = "classic"


def _psnr(m: dict) -> float:
    """A material row's PSNR; identical (None with pixels) is +inf."""
    p = m.get("psnr_db")
    return math.inf if p is None else p


def choose(per_material: dict[str, dict[str, dict]], ratios: dict[str, float | None], budget_db: float,
           order: list[str]) -> dict[str, dict]:
    """Material -> {"variant", "psnr_db", "ratio", "why"}. ``per_material``: variant ->
    material -> ``attribution.per_material`` row; ``ratios``: variant -> its time ratio to
    classic (None when not timed: ranked after every timed one); ``order``: the variants in the
    plan's order, which breaks ties."""
    def cost(v):
        r = 1.0 if v == REFERENCE else ratios.get(v)
        return (math.inf if r is None else r, order.index(v) if v in order else len(order))
    materials = sorted({m for rows in per_material.values() for m in rows})
    out = {}
    for mat in materials:
        seen = {v: rows[mat] for v, rows in per_material.items() if mat in rows}
        if all(r.get("pixels", 0) == 0 for r in seen.values()):
            pick = min(seen, key=cost)
            out[mat] = {"variant": pick, "psnr_db": None, "ratio": ratios.get(pick),
                        "why": "no pixel of it in view: nothing to measure, the cheapest variant"}
            continue
        within = [v for v, r in seen.items() if _psnr(r) >= budget_db] + [REFERENCE]
        pick = min(dict.fromkeys(within), key=cost)
        p = None if pick == REFERENCE else seen[pick].get("psnr_db")
        others = len(within) - 1
        out[mat] = {"variant": pick, "psnr_db": p, "ratio": 1.0 if pick == REFERENCE else ratios.get(pick),
                    "why": (f"the cheapest of {others} variant(s) within {budget_db:g} dB, and classic"
                            if pick != REFERENCE else
                            f"no variant within {budget_db:g} dB on its pixels: the reference" if not others else
                            f"classic is cheaper than the {others} variant(s) within {budget_db:g} dB")}
    return out
