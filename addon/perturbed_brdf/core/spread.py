"""How unlike a map's neighbouring texels are: the angle between adjacent texels' normals, its
*neighbour spread*, as a distribution and how much of the map it covers.

Why it matters: a filtered read (Linear, Cubic, a mip-map) blends neighbouring texels. Where
they are alike, a blend of the offset map's channels is the blend of normals classic makes; where
they are not, the exact method's blended offset is shorter than one, its cosines scaled by that
length and its lobe dimmer (``lobe_loss``): on a glossy material the difference shows. What
``core.choice.choose_filtered`` reads beside the camera's footprint.

The measure streams: a bake adds its normals band by band (``Spread.add``), so a map of any
size is measured in its bake's memory; the angles are binned at ``BIN_DEG``, the largest kept
to 1e-5 degrees.
"""
from __future__ import annotations

import math

import numpy as np

#: Width of a histogram bin, degrees: the percentiles are this fine (an edge's bin's upper end).
BIN_DEG = 0.01
_BINS = int(round(180.0 / BIN_DEG)) + 1
#: The angles (degrees) whose shares of adjacent pairs the record keeps.
SHARE_ABOVE_DEG = (1.0, 5.0, 10.0)
#: The percentiles of the pairs' angles the record keeps.
PERCENTILES = (50.0, 90.0, 99.0)
EDGES = ("wrap", "clamp")


def pair_angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The angles (radians) between the normals ``a`` and ``b`` (... x 3, any length):
    atan2(|a x b|, a . b), exact at small angles, where acos(a . b) keeps half its digits. In
    float32: within 1e-5 degrees, a thousandth of a bin, at a third of float64's cost (a bake
    measures every texel twice). Component by component: the products ``np.cross`` and
    ``einsum`` form, in their order, at half their cost."""
    a = np.asarray(a, dtype=np.float32)
    b = np.asarray(b, dtype=np.float32)
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    return np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz), ax * bx + ay * by + az * bz)


class Spread:
    """The neighbour spread of one map, its rows added top to bottom in bands (``add``), read by
    ``record``. ``edges``: ``wrap`` (a tiling map: the last column's neighbour is the first, the
    last row's the first) or ``clamp`` (no pair across a border)."""

    def __init__(self, edges: str = "wrap"):
        if edges not in EDGES:
            raise ValueError(f"edges must be one of {', '.join(EDGES)}, not {edges!r}")
        self.edges = edges
        self.hist = np.zeros(_BINS, dtype=np.int64)
        self.largest = 0.0
        self._first = self._last = None
        self._rows = 0

    def _count(self, angles: np.ndarray) -> None:
        if angles.size:
            hist, largest = _binned(angles)
            self.hist += hist
            self.largest = max(self.largest, largest)

    def add(self, normals: np.ndarray) -> None:
        """The next rows (rows x W x 3, unit normals) of the map."""
        n = np.asarray(normals, dtype=np.float32)
        if n.ndim != 3 or n.shape[2] != 3:
            raise ValueError(f"normals must be rows x W x 3, not {n.shape}")
        if n.shape[0] == 0:
            return
        if self.edges == "wrap" and n.shape[1] > 1:
            self._count(pair_angles(n, np.roll(n, -1, axis=1)))
        else:
            self._count(pair_angles(n[:, :-1], n[:, 1:]))
        self._count(pair_angles(n[:-1], n[1:]))
        if self._last is not None:
            self._count(pair_angles(self._last, n[0]))
        if self._first is None:
            self._first = n[0].copy()
        self._last = n[-1].copy()
        self._rows += n.shape[0]

    def record(self) -> dict:
        """What the map's record keeps: the pairs, the largest angle and the ``PERCENTILES``
        (degrees; a percentile is its bin's upper end), and the share of pairs above each of
        ``SHARE_ABOVE_DEG``."""
        hist = self.hist.copy()
        largest = self.largest
        if self.edges == "wrap" and self._rows > 1:  # the last row's neighbour is the first
            extra, top = _binned(pair_angles(self._last, self._first))
            hist += extra
            largest = max(largest, top)
        pairs = int(hist.sum())
        out = {"pairs": pairs, "edges": self.edges, "max_deg": round(largest, 6)}
        cum = np.cumsum(hist)
        for p in PERCENTILES:
            k = int(np.searchsorted(cum, math.ceil(pairs * p / 100.0))) if pairs else 0
            out[f"p{p:g}_deg"] = round(min((k + 1) * BIN_DEG, largest), 6) if pairs else 0.0
        out["share_above_deg"] = {f"{t:g}": (float(hist[int(round(t / BIN_DEG)):].sum()) / pairs if pairs else 0.0)
                                  for t in SHARE_ABOVE_DEG}
        return out


def _binned(angles: np.ndarray) -> tuple[np.ndarray, float]:
    """(the histogram of ``angles``, radians, in ``BIN_DEG`` bins; the largest, degrees); a
    zero-length normal's NaN counts as 180 degrees, as unlike as can be."""
    deg = np.degrees(angles.ravel())
    deg = np.where(np.isfinite(deg), deg, 180.0)
    hist = np.bincount(np.minimum((deg / BIN_DEG).astype(np.int64), _BINS - 1), minlength=_BINS)
    return hist, float(deg.max())


def measure(normals: np.ndarray, edges: str = "wrap") -> dict:
    """``Spread.record`` of a whole map (H x W x 3 unit normals)."""
    s = Spread(edges)
    s.add(normals)
    return s.record()


def shortening(angle: float) -> float:
    """|m| of the even blend of two unit normals ``angle`` (radians) apart, the shortest a linear
    filter between two texels makes: cos(angle / 2)."""
    return math.cos(angle / 2.0)


def lobe_loss(angle: float, exponent: float) -> float:
    """The share of the peak the exact method loses between two texels ``angle`` apart where its
    blended offset is not renormalized: its cosines scaled by ``shortening``, so the specular
    lobe cos^n by the n-th power (the diffuse term, n = 1, by the first)."""
    return 1.0 - shortening(angle) ** max(float(exponent), 1.0)
