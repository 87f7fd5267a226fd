"""Which material each pixel shows, and every material's error (numpy only, no bpy).

``harness.scene_file.material_ids`` renders the material numbers at the pixel centres. A pixel
counts for a material when it and its eight neighbours show that material: an edge pixel of the
beauty render mixes what its filter footprint covers, so it belongs to no one material. The whole
image's metrics keep every pixel.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import metrics


#: ``harness.scene_file.material_ids``' flat colour of material number k: (k, G, B). The fixed G
#: and B tell it from anything else the camera sees (an object with no material, lit grey; a
#: visible lamp; the empty background): such a pixel shows no material.
ID_GREEN, ID_BLUE = 0.25, 0.75


def read_ids(path: Path) -> np.ndarray:
    """The material numbers of a ``material_ids`` render: (rows, cols) int, file row order, 0
    where the pixel is not one of its flat colours."""
    from ..core import imageio
    px = imageio.read_image(path)[0]
    k = np.rint(px[..., 0])
    flat = (np.abs(px[..., 0] - k) < 1e-3) & (np.abs(px[..., 1] - ID_GREEN) < 1e-3) & \
        (np.abs(px[..., 2] - ID_BLUE) < 1e-3)
    return np.where(flat, k, 0).astype(np.int32)


def read_levels(path: Path) -> np.ndarray:
    """An 8-bit display image (``harness.scene_file.save_display``) as levels (rows, cols, 3), file
    row order."""
    from ..core import imageio
    return np.rint(imageio.read_image(path)[0][..., :3] * 255.0).astype(np.int16)


def interior(ids: np.ndarray) -> np.ndarray:
    """``ids`` where the pixel and its eight neighbours agree, 0 elsewhere (and on the border)."""
    h, w = ids.shape
    out = np.zeros_like(ids)
    core = ids[1:-1, 1:-1]
    same = np.ones(core.shape, bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            same &= ids[1 + dy:h - 1 + dy, 1 + dx:w - 1 + dx] == core
    out[1:-1, 1:-1] = np.where(same, core, 0)
    return out


def per_material(ref: np.ndarray, img: np.ndarray, ids: np.ndarray, names: dict[int, str],
                 only: set[str] | None = None, display: tuple[np.ndarray, np.ndarray] | None = None) -> dict[str, dict]:
    """Every material's error of ``img`` against ``ref`` (rows, cols, 3) on its interior pixels
    (``interior``): pixels, PSNR (peak 1), RMSE, max abs and the share of 8-bit display values
    that differ (PSNR None: identical). ``only``: the materials to give (the converted ones).
    ``display``: the two images as the file shows them (``read_levels``), for the errors a person
    sees (``metrics.display_errors``)."""
    inner = interior(ids)
    levels = metrics.levels_off(*display) if display is not None else None
    out = {}
    for k, name in sorted(names.items()):
        if only is not None and name not in only:
            continue
        mask = inner == k
        n = int(mask.sum())
        if n == 0:
            out[name] = {"pixels": 0}
            continue
        a, b = ref[mask], img[mask]
        p = metrics.psnr(a, b)
        out[name] = {"pixels": n, "psnr_db": None if math.isinf(p) else p, "rmse": metrics.rmse(a, b),
                     "max_abs": metrics.max_abs(a, b), "share_8bit_differs": metrics.share_8bit_differs(a, b)}
        if levels is not None:
            out[name]["display"] = metrics.display_errors(levels[mask])
    return out
