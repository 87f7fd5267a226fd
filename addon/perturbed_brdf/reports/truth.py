"""The ground truth of a comparison and the criterion it is trusted by.

The truth is classic normal mapping in Cycles on the packed normal map, which Cycles reads
texel by texel (bilinear, no mip-maps), at many samples per pixel: the pixel filter's jittered
samples integrate the shading over each pixel's footprint (Cycles' 1.5-px Blackman-Harris
filter; EEVEE's film filter is 1.5 px wide too). It is rendered with two seeds; their mean is the truth,
and half the RMSE between them is the RMSE of its own noise (each seed's noise is sigma, the
mean's sigma / sqrt 2, their difference's sigma sqrt 2).

**Criterion**: the truth's noise is at most ``1 / TRUTH_MARGIN`` of every row's RMSE against it,
so that noise adds at most ``sqrt(1 + 1/MARGIN^2) - 1`` (0.5 % at 10) to any row's error.

**Rounds** (``next_samples``): the truth is rendered with ``FIRST_FACTOR`` times the rows' samples
first, then samples are added, with new seeds, only while the margin falls short of
``TRUTH_MARGIN * SAFETY``, up to a cap (``TRUTH_FACTOR`` times the rows' samples by default). Each
round renders its two seeds afresh at its total (a stratified render converges faster than
independent ones averaged), and the last round is the truth.
"""
from __future__ import annotations

import math

import numpy as np

from ..core import imageio
from ..harness import metrics

#: The truth's samples per pixel by default: this many times the rows'. A row's own noise is
#: then sqrt(64) * sqrt(2) = 11.3 times the truth's, above the margin even for classic itself.
TRUTH_FACTOR = 64
TRUTH_MARGIN = 10.0
#: The first round's samples, times the rows'.
FIRST_FACTOR = 4
#: Rounds stop when the margin is this many times the criterion's. The criterion is checked
#: against each run's own rows (a cached truth too, which gets more rounds where it falls
#: short), so the factor only spares a near miss a round next time.
SAFETY = 1.1
CRITERION = (f"the truth's noise (half the RMSE between its two seeds) is at most 1/{TRUTH_MARGIN:g} of every "
             f"row's RMSE against it, so it adds at most {100 * (np.sqrt(1 + TRUTH_MARGIN ** -2) - 1):.1f} % "
             "to any row's error")


def load(entry: dict) -> tuple[np.ndarray, float, float]:
    """(the truth image, its noise RMSE, the PSNR between the two seeds) from a worker's entry."""
    a, b = (imageio.read_image(p)[0][..., :3].astype(np.float64) for p in entry["paths"][:2])
    return (a + b) / 2, metrics.rmse(a, b) / 2, metrics.psnr(a, b)


def against(truth: np.ndarray, img: np.ndarray) -> dict:
    """A row's error against the truth (linear RGB, PSNR peak 1, like every PSNR here)."""
    return {"rmse": metrics.rmse(truth, img), "psnr_db": metrics.psnr(truth, img),
            "max_abs": metrics.max_abs(truth, img), "share_8bit_differs": metrics.share_8bit_differs(truth, img)}


def assess(noise_rmse: float, row_rmses) -> dict:
    """Whether the truth meets ``CRITERION`` against these rows' RMSEs."""
    rows = [r for r in row_rmses if r is not None]
    smallest = min(rows) if rows else None
    margin = (smallest / noise_rmse if noise_rmse > 0 else float("inf")) if smallest is not None else None
    return {"noise_rmse": noise_rmse, "smallest_row_rmse": smallest, "margin": margin,
            "required_margin": TRUTH_MARGIN, "converged": margin is not None and margin >= TRUTH_MARGIN,
            "criterion": CRITERION}


def next_samples(history: list[tuple[int, float | None]], cap: int) -> int | None:
    """The samples of the truth's next round, or None when it is done: the margin holds
    with ``SAFETY``, there is no row to hold it against, or the cap is reached. ``history``:
    (samples, margin) of each round so far. A margin grows as a power of the samples:
    the square root for independent samples, faster where Cycles' stratified samples converge
    faster; the power is fitted to the last two rounds (between 1/2 and 3/2; 1/2 after the
    first), and the next round has what it asks with 10 % to spare, 1.5 to 4 times this one's."""
    samples, margin = history[-1]
    target = TRUTH_MARGIN * SAFETY
    if margin is None or margin >= target or samples >= cap:
        return None
    power = 0.5
    if len(history) > 1 and history[-2][1]:
        (n0, m0), (n1, m1) = history[-2], history[-1]
        if n1 > n0 and m1 > 0 and m0 > 0:
            power = min(1.5, max(0.5, math.log(m1 / m0) / math.log(n1 / n0)))
    want = math.ceil(1.1 * samples * (target / max(margin, 1e-6)) ** (1 / power))
    return int(min(cap, 4 * samples, max(math.ceil(1.5 * samples), want)))


def seeds_of_round(r: int) -> tuple[int, int]:
    """The two seeds in round ``r`` (0-based): 1, 2 first, then 3, 4, ..."""
    return 2 * r + 1, 2 * r + 2
