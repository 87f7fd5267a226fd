"""Image metrics against a reference render (numpy; FLIP from the ``flip-evaluator`` package).

Renders are linear (Cycles, view transform Standard): RMSE, PSNR and max abs are computed on
the linear RGB values; the display image is the sRGB encoding of the values clipped to [0, 1]
(what Standard shows), and FLIP and the 8-bit share are computed on it.
"""
from __future__ import annotations

import math

import numpy as np


def to_display(linear: np.ndarray) -> np.ndarray:
    """sRGB-encoded display values in [0, 1] (IEC 61966-2-1) of linear RGB."""
    x = np.clip(np.asarray(linear, np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def to_8bit(linear: np.ndarray) -> np.ndarray:
    return np.round(to_display(linear) * 255.0).astype(np.uint8)


def rmse(ref: np.ndarray, img: np.ndarray) -> float:
    d = np.asarray(img, np.float64) - np.asarray(ref, np.float64)
    return float(np.sqrt(np.mean(d * d)))


def psnr(ref: np.ndarray, img: np.ndarray, peak: float = 1.0) -> float:
    """PSNR in dB with peak 1 (display white); +inf for identical images (JSON: null)."""
    e = rmse(ref, img)
    return math.inf if e == 0 else 20.0 * math.log10(peak / e)


def max_abs(ref: np.ndarray, img: np.ndarray) -> float:
    return float(np.max(np.abs(np.asarray(img, np.float64) - np.asarray(ref, np.float64))))


def share_8bit_differs(ref: np.ndarray, img: np.ndarray) -> float:
    """Share of pixels whose 8-bit display value differs in any channel."""
    return float(np.mean(np.any(to_8bit(ref) != to_8bit(img), axis=-1)))


def flip_mean(ref: np.ndarray, img: np.ndarray) -> tuple[float, np.ndarray]:
    """Mean LDR FLIP of the display images, and the error map (H, W) in [0, 1]."""
    import flip_evaluator
    r = to_display(ref).astype(np.float32)
    t = to_display(img).astype(np.float32)
    emap, mean, _ = flip_evaluator.evaluate(r, t, "LDR", inputsRGB=True, applyMagma=False)
    emap = np.asarray(emap, np.float32)
    if emap.ndim == 3:
        emap = emap[..., 0]
    return float(mean), emap


def levels_off(ref8: np.ndarray, img8: np.ndarray) -> np.ndarray:
    """Per pixel, the largest channel difference of two 8-bit display images, in levels (int)."""
    d = np.abs(np.asarray(img8, np.int16) - np.asarray(ref8, np.int16))
    return d.max(axis=-1) if d.ndim == 3 else d


#: The display-referred statistic a budget is checked against: this percentile of ``levels_off``
#: over a material's pixels (an attained level: numpy's "higher" method).
DISPLAY_PERCENTILE = 99


def display_errors(levels: np.ndarray) -> dict:
    """What a person sees of an error, from ``levels_off`` on some pixels: its 99th percentile
    and maximum in 8-bit levels, and the share of pixels more than one level off."""
    lv = np.asarray(levels).ravel()
    if lv.size == 0:
        return {}
    return {"levels_p99": int(np.percentile(lv, DISPLAY_PERCENTILE, method="higher")), "levels_max": int(lv.max()),
            "share_over_1_level": float(np.mean(lv > 1))}


def all_metrics(ref: np.ndarray, img: np.ndarray) -> dict:
    f, _ = flip_mean(ref, img)
    p = psnr(ref, img)
    return {"rmse": rmse(ref, img), "psnr_db": None if math.isinf(p) else p, "max_abs": max_abs(ref, img),
            "flip_mean": f, "share_8bit_differs": share_8bit_differs(ref, img)}
