"""The measures of a shadow test on the box scene (``inside_blender.eevee_shadow_cases``):
the plane's pixels the lamp lights (the box's footprint left out, from its geometry), less the
reference's penumbra (where its visibility, shadowed over unshadowed, changes by more than 0.1
within a pixel's 3x3 neighbours) with a 2-pixel border; error relative to the reference,
floored at 5 % of the median lit value; a pixel is in shadow below half its unshadowed value."""
import numpy as np
from scipy import ndimage

BORDER_PX = 2


def plane(r):
    """The camera's pixels that see the plane (not the box's top), from the scene's geometry."""
    n, half = r["res"], r["half"]
    c = -half + (np.arange(n) + 0.5) * 2 * half / n
    x, y = np.meshgrid(c, c)  # row 0 at the bottom, as rendered
    (bx, by, _), e = r["box"]["centre"], r["box"]["edge"] / 2 + 2 * half / n
    return ~((abs(x - bx) < e) & (abs(y - by) < e))


def judge(r, kind, ours_key, ref_key, where=None, pair: str = "ref"):
    """The measures of ``ours_key`` against ``ref_key`` (``where``: the pixels to look at,
    default the plane's); the lit pixels, the shadow and its penumbra are those of the
    reference ``kind/pair/on`` over ``kind/pair/off``."""
    img = r["renders"]
    on, off, ours, ref = img[f"{kind}/{pair}/on"], img[f"{kind}/{pair}/off"], img[ours_key], img[ref_key]
    lit = (plane(r) if where is None else where) & (off > 0.02 * np.percentile(off, 99))
    ratio = np.where(lit, on / np.where(lit, off, 1.0), 1.0)
    shadow = lit & (ratio < 0.5)
    # the penumbra: where the visibility changes, by over 0.1 within a pixel's 3x3 neighbours
    spread = ndimage.maximum_filter(ratio, size=3) - ndimage.minimum_filter(ratio, size=3)
    edge = (spread > 0.1) | (ndimage.binary_dilation(shadow) & ~shadow)
    penumbra = ndimage.binary_dilation(edge, iterations=BORDER_PX)
    judged = lit & ~penumbra
    floor = 0.05 * np.median(off[lit])
    rel = np.abs(ours - ref) / np.maximum(ref, floor)
    shade_ref, shade_ours = (ref < 0.5 * off) & lit, (ours < 0.5 * off) & lit
    union = (shade_ref | shade_ours).sum()
    return {"p99": float(np.percentile(rel[judged], 99)), "max": float(rel[judged].max()),
            "judged": int(judged.sum()), "lit": int(lit.sum()), "shadow_px": int(shade_ref.sum()),
            "ours_shadow_px": int(shade_ours.sum()),
            "judged_shadow_px": int((shadow & judged).sum()),
            "iou": float((shade_ref & shade_ours).sum() / union) if union else 1.0,
            "agree": float((shade_ref == shade_ours)[lit].mean())}
