#!/usr/bin/env python3
"""Refit the coefficients of our improved sine approximations (prints Python tables).

The fits are minimax on dense float64 grids: Lawson's iteratively reweighted least squares
for the cubics, Nelder-Mead on the worst weighted error for the Newton seeds, and an outer
Nelder-Mead on the range bounds that balances the ranges. The printed tables are what
``perturbed_brdf/core/sines.py`` holds; rerun this to reproduce or change them.

Usage: fit_sines.py [--ranges-cubic 3] [--ranges-seed 5]
"""
from __future__ import annotations

import argparse

import numpy as np
from scipy.optimize import minimize

from perturbed_brdf.core import sines

TAU = 0.02  # seed fits: weight 1/max(sin, TAU): relative error above S = 1e-4, absolute below


def lawson_cubic(u: np.ndarray, target: np.ndarray, iters: int = 200) -> tuple[np.ndarray, float]:
    """Minimax cubic in u (abs. error) by Lawson's algorithm; returns (a3..a0, max error)."""
    A = np.vander(u, 4)
    w = np.full(u.size, 1.0 / u.size)
    best = (None, np.inf)
    for _ in range(iters):
        sw = np.sqrt(w)
        coef = np.linalg.lstsq(A * sw[:, None], target * sw, rcond=None)[0]
        err = np.abs(A @ coef - target)
        if err.max() < best[1]:
            best = (coef, err.max())
        w = w * err
        w /= w.sum()
    return best


def fit_cubic_u(n_ranges: int) -> sines.PiecewiseCubic:
    def fit(bounds):
        edges = np.concatenate([[0.0], np.sort(bounds), [1.0]])
        coeffs, errs = [], []
        for lo, hi in zip(edges[:-1], edges[1:]):
            u = np.linspace(lo, hi, 2000)
            c, e = lawson_cubic(u, np.sqrt(u * (2.0 - u)))
            coeffs.append(c)
            errs.append(e)
        return coeffs, errs

    x0 = np.log(np.geomspace(1e-3, 0.3, n_ranges - 1))
    res = minimize(lambda lb: max(fit(np.exp(lb))[1]), x0, method="Nelder-Mead",
                   options={"xatol": 1e-4, "fatol": 1e-7, "maxiter": 400})
    bounds = np.sort(np.exp(res.x))
    coeffs, errs = fit(bounds)
    print(f"# cubic_u: per-range max abs error {[f'{e:.2e}' for e in errs]}")
    return sines.PiecewiseCubic("u", tuple(float(f"{b:.4g}") for b in bounds),
                                tuple(tuple(float(f"{x:.9g}") for x in c) for c in coeffs))


def seed_error(iteration: str, steps: int, ab, s: np.ndarray) -> np.ndarray:
    t = sines.RangedSeed(iteration, (), (tuple(ab),), steps)
    x = sines.eval_ranged_seed(np.sqrt(1.0 - s), t)
    ref = np.sqrt(s)
    return np.abs(x - ref) / np.maximum(ref, TAU)


def fit_range(iteration: str, steps: int, lo: float, hi: float) -> tuple[np.ndarray, float]:
    """Minimax (a, b) of the seed on S in [lo, hi], the Newton steps included."""
    s = np.geomspace(max(lo, 1e-9), hi, 600) if lo == 0 else np.geomspace(lo, hi, 600)
    s = np.concatenate([[lo], s])
    f = lambda ab: seed_error(iteration, steps, ab, s).max()
    m = np.sqrt(max(lo, hi * 1e-3) * hi)  # geometric middle of the range
    if iteration == "heron":  # tangent of sqrt at the middle
        start = [np.sqrt(m) / 2, 0.5 / np.sqrt(m)]
    else:  # tangent of 1/sqrt at the middle
        start = [1.5 / np.sqrt(m), -0.5 / m ** 1.5]
    best = None
    for scale in (1.0, 0.8, 1.25):
        r = minimize(f, [start[0] * scale, start[1]], method="Nelder-Mead",
                     options={"xatol": 1e-12, "fatol": 1e-12, "maxiter": 3000})
        if best is None or r.fun < best.fun:
            best = r
    return best.x, float(best.fun)


def fit_seeds(iteration: str, steps: int, n_ranges: int) -> sines.RangedSeed:
    """Geometric range bounds from s1 to 1 (the weighted error is scale-free above TAU^2),
    with s1 scanned so that the worst range is as good as it gets."""
    best = None
    for s1 in np.geomspace(1e-6, 1e-2, 13):
        edges = np.concatenate([[0.0], np.geomspace(s1, 1.0, n_ranges)])
        fits = [fit_range(iteration, steps, lo, hi) for lo, hi in zip(edges[:-1], edges[1:])]
        worst = max(e for _, e in fits)
        if best is None or worst < best[0]:
            best = (worst, edges, fits)
    worst, edges, fits = best
    print(f"# {iteration} x{steps}: per-range max weighted error {[f'{e:.2e}' for _, e in fits]}")
    return sines.RangedSeed(iteration, tuple(float(f"{b:.4g}") for b in edges[1:-1]),
                            tuple(tuple(float(f"{x:.9g}") for x in ab) for ab, _ in fits), steps)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ranges-cubic", type=int, default=3)
    ap.add_argument("--ranges-seed", type=int, default=5)
    ap.add_argument("--seeds-only", action="store_true")
    args = ap.parse_args()
    if not args.seeds_only:
        print(repr(fit_cubic_u(args.ranges_cubic)))
    print(repr(fit_seeds("heron", 1, args.ranges_seed)))
    print(repr(fit_seeds("rsqrt", 2, args.ranges_seed)))


if __name__ == "__main__":
    main()
