"""How many texels a pixel covers: whether a renderer that mip-maps minifies a map in a view.

A GPU picks the mip level from ``rho = max(|d(uv * size)/dx|, |d(uv * size)/dy|)``, the texel
footprint of one pixel step along x and along y; above one texel the map is minified and its
filtered normals are shorter than one (``brdf.FILTERED``). Here rho is measured at points of
each triangle, by casting the rays of the next pixel along x and y onto the triangle's plane,
so perspective and grazing angles are exact at those points (no render needed).
"""
from __future__ import annotations

import numpy as np

#: Above this many texels a pixel the map is minified (one texel a pixel, to rounding, is not).
MINIFIED_ABOVE = 1.01
#: Barycentric sample points per triangle: the vertices, edge thirds and the interior of a
#: 3-step grid (10 points), so that a large perspective triangle is not judged by its centre.
_STEPS = 3
#: At most this many triangles are sampled (evenly by index): Create Material runs this on the
#: user's mesh, and ten points of a million triangles would hold gigabytes of float64 arrays.
MAX_TRIANGLES = 20000


def _barycentric_grid(steps: int = _STEPS) -> np.ndarray:
    pts = [(i / steps, j / steps) for i in range(steps + 1) for j in range(steps + 1 - i)]
    b = np.array(pts)
    return np.column_stack([1 - b.sum(1), b])  # (S, 3)


def texels_per_pixel(tri_world, tri_uv, view_proj, resolution, map_size) -> np.ndarray:
    """rho at the visible sample points of every triangle (1-D, possibly empty).

    ``tri_world`` (F, 3, 3) world positions, ``tri_uv`` (F, 3, 2) UVs, ``view_proj`` the 4 x 4
    matrix from world to clip space (camera projection times the camera's inverse world matrix),
    ``resolution`` (W, H) pixels, ``map_size`` (width, height) texels. A point is visible when it
    lies in front of the camera and inside the frame; back faces count (a sheet seen from behind).
    A mesh of more than ``MAX_TRIANGLES`` is judged by an even sample of that many.
    """
    P = np.asarray(tri_world, np.float64)
    U = np.asarray(tri_uv, np.float64) * np.asarray(map_size, np.float64)  # texel units
    if len(P) > MAX_TRIANGLES:
        keep = np.linspace(0, len(P) - 1, MAX_TRIANGLES).astype(np.int64)
        P, U = P[keep], U[keep]
    M = np.asarray(view_proj, np.float64)
    W, H = (float(x) for x in resolution)
    if P.size == 0:
        return np.zeros(0)
    bary = _barycentric_grid()
    X = np.einsum("sk,fkc->fsc", bary, P)  # (F, S, 3) sample points
    clip = np.concatenate([X, np.ones(X.shape[:-1] + (1,))], -1) @ M.T
    w = clip[..., 3]
    with np.errstate(all="ignore"):
        ndc = clip[..., :2] / w[..., None]
    px = (ndc + 1) * 0.5 * np.array([W, H])
    visible = (w > 0) & np.all((px >= 0) & (px <= [W, H]), -1)
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    n = np.cross(e1, e2)
    ok = np.linalg.norm(n, axis=-1) > 0  # degenerate triangles have no plane
    inv_m = np.linalg.inv(M)
    g11, g12, g22 = (np.sum(e1 * e1, -1), np.sum(e1 * e2, -1), np.sum(e2 * e2, -1))
    det = g11 * g22 - g12 * g12

    def uv_at(pix):
        """UV (texels) where the ray through pixel position ``pix`` (F, S, 2) meets each plane."""
        nd = pix / np.array([W, H]) * 2 - 1
        near = np.concatenate([nd, -np.ones(nd.shape[:-1] + (1,)), np.ones(nd.shape[:-1] + (1,))], -1) @ inv_m.T
        far = np.concatenate([nd, np.ones(nd.shape[:-1] + (2,))], -1) @ inv_m.T
        o = near[..., :3] / near[..., 3:4]
        d = far[..., :3] / far[..., 3:4] - o
        t = np.sum(n[:, None] * (P[:, None, 0] - o), -1) / np.sum(n[:, None] * d, -1)
        q = o + t[..., None] * d - P[:, None, 0]
        r1, r2 = np.sum(q * e1[:, None], -1), np.sum(q * e2[:, None], -1)
        b1 = (g22[:, None] * r1 - g12[:, None] * r2) / det[:, None]
        b2 = (g11[:, None] * r2 - g12[:, None] * r1) / det[:, None]
        return U[:, None, 0] + b1[..., None] * (U[:, None, 1] - U[:, None, 0]) + \
            b2[..., None] * (U[:, None, 2] - U[:, None, 0])
    with np.errstate(all="ignore"):
        base = uv_at(px)
        dx = uv_at(px + [1.0, 0.0]) - base
        dy = uv_at(px + [0.0, 1.0]) - base
        rho = np.maximum(np.linalg.norm(dx, axis=-1), np.linalg.norm(dy, axis=-1))
    keep = visible & ok[:, None] & np.isfinite(rho)
    return rho[keep]


def summary(rho: np.ndarray) -> dict:
    """What the choice reads: the largest footprint and the share of points minified."""
    rho = np.asarray(rho, np.float64)
    if rho.size == 0:
        return {"points": 0, "max_texels_per_pixel": None, "minified_share": None}
    return {"points": int(rho.size), "max_texels_per_pixel": float(rho.max()),
            "median_texels_per_pixel": float(np.median(rho)),
            "minified_share": float(np.mean(rho > MINIFIED_ABOVE))}
