"""Accuracy of the sine approximations: on sin itself and on the shaded specular radiance.

These are the numbers the sine report prints and the ``auto`` choice of approximation uses.
All reference values are float64 ``sqrt`` on dense grids. For float32 evaluation the
reference is the float64 sine of the float32-rounded input, so that the method's own error is
measured and not the rounding of cos g itself (which alone costs up to 2.4e-4 in sin near 1).
"""
from __future__ import annotations

import functools
import os

from dataclasses import dataclass

import numpy as np

from . import brdf, sines

GRID = 2_000_001  # points per dense grid


@dataclass(frozen=True)
class Claim:
    """One accuracy claim of the paper, on ``variable`` ("cos" or "sin2") in [lo, hi]."""

    id: str
    method: str
    variable: str
    lo: float
    hi: float
    metric: str  # "max_rel" or "max_abs"
    paper: float
    lo_open: bool = False  # the paper's range excludes lo


PAPER_CLAIMS: tuple[Claim, ...] = (
    Claim("cubic_r1", "cubic", "cos", 0.0, 0.89, "max_rel", 0.0154),
    Claim("cubic_r2", "cubic", "cos", 0.89, 0.99, "max_rel", 0.017, lo_open=True),
    Claim("cubic_r3", "cubic", "cos", 0.99, 0.9998, "max_abs", 0.013, lo_open=True),
    Claim("heron4_s_gt_0.002", "heron4", "sin2", 0.002, 1.0, "max_rel", 0.0022, lo_open=True),
    Claim("heron2_s_gt_0.005", "heron2", "sin2", 0.005, 1.0, "max_rel", 0.002, lo_open=True),
    Claim("heron2_s_0.0003_0.005", "heron2", "sin2", 0.0003, 0.005, "max_rel", 0.013),
)

#: a claim "max error <= X" reproduces when ours is <= X, with 1 % slack for the printed rounding
REPRODUCE_SLACK = 1.01
#: The paper's timings of one sine evaluation (cycles, Intel Core 2): its speed claim.
PAPER_CYCLES: dict[str, int] = {"exact": 70, "heron4": 61, "heron2": 31}


def _cos_grid(variable: str, lo: float, hi: float, lo_open: bool, n: int = GRID) -> np.ndarray:
    x = np.linspace(lo, hi, n)
    if lo_open:
        x = x[1:]
    return x if variable == "cos" else np.sqrt(1.0 - x)  # S = sin^2 -> c = sqrt(1 - S)


def measure(method: str, variable: str, lo: float, hi: float, metric: str,
            lo_open: bool = False, dtype=np.float64, grid: int = GRID) -> float:
    """Max relative or absolute error of ``method`` on the dense grid of ``variable`` in [lo, hi]."""
    c = _cos_grid(variable, lo, hi, lo_open, grid).astype(dtype)
    cd = c.astype(np.float64)
    ref = np.sqrt((1.0 - cd) * (1.0 + cd))
    err = np.abs(sines.sin_from_cos(c, method, dtype).astype(np.float64) - ref)
    if metric == "max_abs":
        return float(err.max())
    ok = ref > 0
    return float((err[ok] / ref[ok]).max())


def claim_results(grid: int = GRID) -> list[dict]:
    """Each paper claim beside our measurement and a verdict (errors as fractions)."""
    out = []
    for cl in PAPER_CLAIMS:
        m = measure(cl.method, cl.variable, cl.lo, cl.hi, cl.metric, cl.lo_open, grid=grid)
        out.append({"id": cl.id, "method": cl.method, "variable": cl.variable,
                    "lo": cl.lo, "hi": cl.hi, "lo_open": cl.lo_open, "metric": cl.metric,
                    "paper": cl.paper, "measured": m,
                    "reproduced": bool(m <= cl.paper * REPRODUCE_SLACK)})
    return out


def heron4_closed_form_vs_iterations(grid: int = GRID) -> float:
    """Max |eq. (8) - four plain Heron steps from 1/4| over S in [0, 1] (the paper: identical)."""
    s = np.linspace(0.0, 1.0, grid)
    x = np.full_like(s, 0.25)
    for _ in range(4):
        x = 0.5 * (x + s / x)
    closed = sines.eval_heron4(np.sqrt(1.0 - s))
    return float(np.max(np.abs(closed - x)))


def highlight_cos_grid(dtype=np.float64, grid: int = GRID) -> np.ndarray:
    """cos g for g in [0, HIGHLIGHT_MAX_DEG], uniform in angle plus a fine grid near g = 0."""
    g = np.concatenate([np.linspace(0.0, sines.HIGHLIGHT_MAX_DEG, grid // 2),
                        np.geomspace(1e-4, 2.0, 20001)])
    return np.cos(np.radians(g)).astype(dtype)


def method_errors(method: str, grid: int = GRID) -> dict:
    """Max errors of one method: full range, highlight range, relative above S = 3e-4; f64 and f32."""
    out: dict = {}
    full = np.cos(np.radians(np.linspace(0.0, 90.0, grid)))
    for tag, dtype in (("", np.float64), ("_f32", np.float32)):
        for rng, c in (("", full), ("_highlight", highlight_cos_grid(grid=grid))):
            cx = c.astype(dtype)
            cd = cx.astype(np.float64)
            ref = np.sqrt((1.0 - cd) * (1.0 + cd))
            err = np.abs(sines.sin_from_cos(cx, method, dtype).astype(np.float64) - ref)
            out[f"max_abs_error{rng}{tag}"] = float(err.max())
            sel = ref * ref >= 3e-4
            out[f"max_rel_error{rng}{tag}"] = float((err[sel] / ref[sel]).max())
    return out


def pareto_front(points: list[tuple[float, float]]) -> list[bool]:
    """True for each (cost, error) point that no other point dominates (<= both, < one)."""
    flags = []
    for i, (c, e) in enumerate(points):
        flags.append(not any((c2 <= c and e2 <= e and (c2 < c or e2 < e))
                             for j, (c2, e2) in enumerate(points) if j != i))
    return flags


# ---------------------------------------------------------------------------------------
# Radiance error


def _angle_grid_deg(hi: float) -> np.ndarray:
    return np.unique(np.concatenate([np.linspace(0.0, hi, 1201), np.geomspace(1e-3, min(hi, 5.0), 400)]))


def radiance_error_curve(method: str, exponent: float, g_deg: np.ndarray,
                         dg_max_deg: float = 30.0, dtype=np.float64) -> np.ndarray:
    """For each base angle g: worst |specular(method) - specular(exact)| over offsets
    dg in [0, dg_max] and both signs, with sin dg exact (the map stores it or is exact)."""
    return _error_curves((method,), exponent, np.asarray(g_deg), dg_max_deg, dtype)[0]


def _error_curves(methods, exponent, g_deg, dg_max_deg, dtype=np.float64) -> list[np.ndarray]:
    """``radiance_error_curve`` for several methods: the exact reference computed once, the
    methods on a thread each (numpy releases the GIL: the cores share the work)."""
    from concurrent.futures import ThreadPoolExecutor
    dg = np.radians(_angle_grid_deg(dg_max_deg)).astype(dtype)[None, :]
    cg = np.cos(np.radians(g_deg)).astype(dtype)[:, None]
    cdg, sdg = np.cos(dg), np.sin(dg)
    with np.errstate(all="ignore"):
        s_ref = sines.sin_from_cos(cg, "exact", np.float64)
        refs = [np.clip(brdf.angle_sum(cg, s_ref, cdg, sdg, sign), 0, 1) ** exponent for sign in (1.0, -1.0)]

    def curve(method):
        worst = np.zeros(cg.shape[0])
        with np.errstate(all="ignore"):
            s_apx = sines.sin_from_cos(cg, method, dtype).astype(np.float64)
            for sign, ref in zip((1.0, -1.0), refs):
                apx = np.clip(brdf.angle_sum(cg, s_apx, cdg, sdg, sign), 0, 1) ** exponent
                worst = np.maximum(worst, np.abs(apx - ref).max(axis=1))
        return worst
    if len(methods) == 1:
        return [curve(methods[0])]
    with ThreadPoolExecutor(max_workers=min(len(methods), os.cpu_count() or 1)) as pool:
        return list(pool.map(curve, methods))


def _visible_grid(exponent: float, dg_max_deg: float) -> np.ndarray:
    g_vis = np.degrees(np.arccos(255.0 ** (-1.0 / max(exponent, 1.0))))
    return _angle_grid_deg(min(90.0, g_vis + dg_max_deg))


def worst_radiance_error(method: str, exponent: float, dg_max_deg: float = 30.0) -> float:
    """Worst specular error (light strength 1) of ``method`` over every base angle that can
    be visible, g in [0, g_vis(n) + dg_max], and offsets up to ``dg_max_deg``."""
    return _worst_errors((method,), float(exponent), float(dg_max_deg))[0]


def _max_cos(d0, d1, phi):
    """max of cos(d - phi) over d in [d0, d1], elementwise (distances below pi)."""
    return np.cos(np.where(phi < d0, d0 - phi, np.where(phi > d1, phi - d1, 0.0)))


#: Columns of the (g, dg) grid bounded together when pruning the worst-error search.
PRUNE_BLOCK = 64


@functools.lru_cache(maxsize=256)
def _worst_errors(methods: tuple[str, ...], exponent: float, dg_max_deg: float) -> tuple[float, ...]:
    """max over the visible (g, dg) grid of ``_error_curves``, without evaluating the grid cells
    that provably cannot hold it (``Create Material`` calls this on a click).

    A block of dg columns of one row g is skipped when an upper bound of its error is below the
    worst error found so far. The bound: for a, b in [0, 1] and n >= 1, |a^n - b^n| <=
    n max(a, b)^(n-1) |a - b|; here |a - b| <= |sin_apx g - sin g| sin dg, and max(a, b) is bounded
    by the largest of c cos d + t sin d = R cos(d - phi) over the block. The cells that are
    evaluated are evaluated exactly as on the whole grid, so the result is the same number (the
    test holds it equal, bit for bit, over the exponents the panel allows).
    """
    n = exponent
    if n < 1:  # the bound needs n >= 1
        curves = _error_curves(methods, n, _visible_grid(n, dg_max_deg), dg_max_deg)
        return tuple(float(c.max()) for c in curves)
    dg = np.radians(_angle_grid_deg(dg_max_deg))
    cdg, sdg = np.cos(dg), np.sin(dg)
    cg = np.cos(np.radians(_visible_grid(n, dg_max_deg)))
    nb = -(-dg.size // PRUNE_BLOCK)
    j0 = np.arange(nb) * PRUNE_BLOCK
    j1 = np.minimum(j0 + PRUNE_BLOCK, dg.size) - 1
    d0, d1 = dg[j0][None, :], dg[j1][None, :]
    c = cg[:, None]
    with np.errstate(all="ignore"):
        s_ref = sines.sin_from_cos(cg, "exact", np.float64)
    out = []
    for method in methods:
        with np.errstate(all="ignore"):
            s_apx = sines.sin_from_cos(cg, method, np.float64).astype(np.float64)
        ds = np.abs(s_apx - s_ref)[:, None]  # rows where it is 0 compute identical values: error 0
        worst = 0.0
        for sign in (1.0, -1.0):
            t = np.maximum(sign * s_apx, sign * s_ref)[:, None]  # c cos d + sign s sin d <= c cos d + t sin d
            with np.errstate(all="ignore"):
                m = np.clip(np.hypot(c, t) * _max_cos(d0, d1, np.arctan2(t, c)) * (1 + 1e-12) + 1e-15, 0, 1)
                ub = np.where(ds > 0, n * m ** (n - 1) * ds * np.sin(d1) * (1 + 1e-9) + n * 1e-14, 0.0)
            ub[~np.isfinite(ub)] = np.inf
            flat = ub.ravel()
            likeliest = np.argpartition(-flat, 8)[:8] if flat.size > 8 else np.arange(flat.size)
            for first in (True, False):  # the likeliest cells, then every cell that could beat them
                cells = likeliest[flat[likeliest] > worst] if first else np.flatnonzero(flat > worst)
                if cells.size == 0:
                    continue
                r, b = np.divmod(cells, nb)
                lens = j1[b] - j0[b] + 1
                ri = np.repeat(r, lens)
                ci = np.repeat(j0[b], lens) + np.arange(lens.sum()) - np.repeat(np.cumsum(lens) - lens, lens)
                with np.errstate(all="ignore"):
                    ref = np.clip(brdf.angle_sum(cg[ri], s_ref[ri], cdg[ci], sdg[ci], sign), 0, 1) ** n
                    apx = np.clip(brdf.angle_sum(cg[ri], s_apx[ri], cdg[ci], sdg[ci], sign), 0, 1) ** n
                    worst = max(worst, float(np.abs(apx - ref).max()))
        out.append(worst)
    return tuple(out)


def worst_errors_full_grid(methods: tuple[str, ...], exponent: float, dg_max_deg: float = 30.0) -> tuple[float, ...]:
    """``_worst_errors`` by evaluating every cell of the grid: the definition it is tested against."""
    curves = _error_curves(tuple(methods), float(exponent), _visible_grid(float(exponent), dg_max_deg), dg_max_deg)
    return tuple(float(c.max()) for c in curves)


def auto_sine(exponent: float, budget: float = 0.5 / 255, dg_max_deg: float = 30.0,
              candidates: tuple[str, ...] | None = None) -> tuple[str, dict]:
    """The cheapest approximation (``Ops.cost``) whose worst radiance error is within ``budget``.

    Returns the name and the reasoning: each candidate's cost and worst error. ``exact``
    always qualifies up to float rounding, so a choice always exists.
    """
    names = tuple(candidates or sines.SINE_NAMES)
    errors = _worst_errors(names, float(exponent), float(dg_max_deg))  # cached: same arguments, same answer
    rows = [{"sine": name, "cost": sines.get(name).ops.cost(), "worst_error": err}
            for name, err in zip(names, errors)]
    ok = [r for r in rows if r["worst_error"] <= budget or r["sine"] == "exact"]
    best = min(ok, key=lambda r: (r["cost"], r["worst_error"]))
    return best["sine"], {"exponent": exponent, "budget": budget, "dg_max_deg": dg_max_deg,
                          "chosen": best["sine"], "candidates": rows}
