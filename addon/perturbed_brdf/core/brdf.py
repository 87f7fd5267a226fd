"""Blinn-Phong specular and Lambert diffuse: classic normal mapping and the angle-perturbed variants.

Conventions (shared with the OSL shader and the node group):

* vectors are arrays of shape (..., 3) in one space (world space in Cycles); ``light`` points
  from the surface to the lamp, ``view`` from the surface to the eye; both are normalized here;
* ``normal`` is the unperturbed shading normal as the renderer supplies it (Cycles flips it
  towards the viewer on backfaces); ``tangent`` the UV tangent; ``B = sign * cross(N, T)``
  exactly as Blender's Normal Map node builds it;
* the texel's offset is given by its tangent-space normal ``(x, y, z)`` (OpenGL convention):
  ``cos dg = z``, ``sin dg = sqrt(x^2 + y^2)``, tilt direction ``d = (x, y) / sin dg``;
* a lamp below the *unperturbed* surface (``N.L <= 0``) lights nothing, for every method, so
  that the methods differ only in how they perturb; the shading cosines are clamped to
  [0, 1] before the power, so an approximation that overshoots cannot exceed cos = 1.

Methods (the order is the OSL ``Method`` selector):

``classic``   N' = normalize(x T + y B + z N); cos g' = H.N', cos q' = L.N' (the reference);
``isotropic`` cos g' = cos g cos dg + s sin g sin dg with one sign s for the whole map (the paper);
``signed``    the same with s = sign(d . (H.T, H.B)): two dot products, no normalization;
``exact``     cos g' = cos g cos dg + sin dg (d . (H.T, H.B)): equals classic for an orthonormal
              frame, needs no normalization and no sin g.

What a variant knows of a *filtered* map (``FILTERED``, the shader's ``Filtered`` selector). A
renderer that mip-maps or bilinearly filters the map (EEVEE, any GPU, OSL's file textures)
averages the stored parts: the filtered normal ``m`` of the cos_dxdy layout is the average of
unit normals, shorter than one where they disagree. Classic normalizes it anyway; exact does not:

``none``         as above (classic renormalizes; exact uses the filtered offset as it comes);
``renormalize``  exact only: cos g' and cos q' divided by ``|m|`` (one reciprocal square root),
                 which makes exact equal classic on the same filtered map;
``toksvig``      also the Toksvig (2005) exponent from the shortening, ``n' = ft n`` with
                 ``ft = |m| / (|m| + n (1 - |m|))``, and the specular scaled by
                 ``(1 + ft n) / (1 + n)`` to keep its energy (classic and exact).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import sines

METHODS: tuple[str, ...] = ("classic", "isotropic", "signed", "exact")
#: One line per method, for the panel and the shader's help.
METHOD_SUMMARY = {
    "classic": "normal mapping: the reference (needs the normal map)",
    "isotropic": "the paper as written: one sign for the whole map, no tangents",
    "signed": "the sign from the texel's tilt direction (needs a map with tilt)",
    "exact": "equals normal mapping, no normalization, no sin g (needs a map with tilt)",
}
#: ``sine_dg`` may also name the map itself: sin dg stored in the map instead of approximated.
SINE_DG_FROM_MAP = "map"
#: What a variant knows of a filtered map (the order is the ``Filtered`` selector's).
FILTERED: tuple[str, ...] = ("none", "renormalize", "toksvig")
FILTERED_SUMMARY = {
    "none": "the map as it comes (classic renormalizes its normal anyway)",
    "renormalize": "exact: the filtered offset renormalized, one reciprocal square root",
    "toksvig": "the filtered offset renormalized and the exponent lowered by its shortening (Toksvig)",
}
#: The methods each ``filtered`` choice applies to (classic renormalizes always).
FILTERED_METHODS = {"none": METHODS, "renormalize": ("exact",), "toksvig": ("classic", "exact")}


def toksvig(length, exponent: float, dtype=np.float32):
    """(n', the specular's scale) for a filtered normal of ``length`` (Toksvig 2005):
    ``ft = |m| / (|m| + n (1 - |m|))``, ``n' = ft n``, scale ``(1 + n') / (1 + n)``. ``|m|``
    above one (a rounded map) counts as one: nothing to widen."""
    t = np.dtype(dtype).type
    m = np.minimum(np.asarray(length, dtype), t(1.0))
    n = t(exponent)
    ft = m / (m + n * (t(1.0) - m))
    ne = ft * n
    return ne, (t(1.0) + ne) / (t(1.0) + n)


@dataclass(frozen=True)
class Texels:
    """Per-texel offsets: tangent-space normal and the offset angle it implies."""

    normal: np.ndarray  # (..., 3) unit tangent-space normal
    cos: np.ndarray  # cos dg = z
    sin: np.ndarray  # sin dg = |(x, y)|
    tilt: np.ndarray  # (..., 2) unit tilt direction; (1, 0) where the texel is flat
    #: (..., 2) sin dg * tilt as a map stores it (layout ``cos_dxdy``), or None: with it the
    #: exact method is cos g cos dg + scaled . (H.T, H.B), no sine and no normalization.
    scaled: np.ndarray | None = None


def texels_from_normal(n_ts, dtype=np.float64) -> Texels:
    """Offsets of tangent-space normals (renormalized; z <= 0 or zero length is an error upstream)."""
    n = np.asarray(n_ts, dtype=dtype)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    xy = n[..., :2]
    s = np.sqrt(np.sum(xy * xy, axis=-1))
    flat = s <= np.finfo(dtype).tiny
    tilt = np.where(flat[..., None], np.array([1.0, 0.0], dtype=dtype),
                    xy / np.where(flat, 1.0, s)[..., None])
    return Texels(n, n[..., 2].copy(), s, tilt)


def _dot(a, b):
    return np.sum(a * b, axis=-1)


def _normalize(v, dtype):
    n = np.sqrt(_dot(v, v))[..., None]
    return v / np.maximum(n, np.finfo(dtype).tiny)


def angle_sum(cos_a, sin_a, cos_b, sin_b, sign):
    """cos(a -+ b) = cos a cos b + sign sin a sin b: the paper's eq. (2) with the sign explicit."""
    return cos_a * cos_b + sign * sin_a * sin_b


@dataclass(frozen=True)
class Shading:
    """Per-pixel results of one light: the effective cosines and the two lobes (unit light)."""

    cos_g: np.ndarray  # effective cos g' (before clamping)
    cos_q: np.ndarray  # effective cos q'
    specular: np.ndarray  # clamp(cos g', 0, 1)^n, zero where the lamp is below the surface
    diffuse: np.ndarray  # clamp(cos q', 0, 1), likewise


def object_frame(normal, tangent, bitangent_sign, matrix, dtype=np.float32):
    """The world frame (T', B') in which an unevenly scaled object's tangent-space normal
    ``(x, y, z)`` gives Blender's: its Normal Map node applies the map in object space and
    carries the result to the world as a normal, ``N' ~ M^-T (x To + y Bo + z No)``; that is
    ``x T' + y B' + z N`` with ``T' = k M^-T To``, ``B' = k M^-T Bo`` and ``k = |M^T N|`` (N of
    unit length). ``To``: the world tangent carried back as a normal and made orthogonal to
    ``No`` (the Tangent node's world tangent is ``M^-T To`` made orthogonal to N). ``matrix``:
    the object's 3 x 3 linear part (world from object). The shader's ``ObjectScale``."""
    t = np.dtype(dtype).type
    M = np.asarray(matrix, dtype)
    Mit = np.linalg.inv(M).T
    N = _normalize(np.asarray(normal, dtype), t)
    T = _normalize(np.asarray(tangent, dtype), t)
    No = N @ M  # rows: M^T N
    k = np.sqrt(_dot(No, No))[..., None]
    No = No / k
    Tw = T @ M
    To = _normalize(Tw - _dot(Tw, No)[..., None] * No, t)
    Bo = t(bitangent_sign) * np.cross(No, To)
    return k * (To @ Mit.T), k * (Bo @ Mit.T)


def shade(method: str, *, normal, tangent, light, view, texels: Texels, exponent: float,
          sine_g: str = "exact", sine_dg: str = "exact", perturb_diffuse: bool = True,
          iso_sign: float = 1.0, bitangent_sign: float = 1.0, matrix=None, filtered: str = "none",
          dtype=np.float32) -> Shading:
    """Evaluate one light for arrays of pixels, in ``dtype`` (float32 is what OSL shades in).

    ``sine_g`` names the approximation of sin g (and sin q) from cos g; ``sine_dg`` that of
    sin dg from cos dg, or ``"map"`` for the map's stored sin dg. No input that is finite
    gives NaN or Inf, including L = -V, grazing or backfacing light, exponents up to 1e4.
    ``matrix``: an unevenly scaled object's 3 x 3 matrix (``object_frame``; the shader's
    ObjectScale): its frame is not orthonormal, so the perturbed normal is normalized too.
    ``filtered``: what the variant knows of a filtered map (``FILTERED``); ``texels`` may then
    hold filtered, shortened offsets (``texels.normal`` of any length for classic).
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if filtered not in FILTERED or method not in FILTERED_METHODS[filtered]:
        raise ValueError(f"filtered {filtered!r} is not a choice for the {method} method; "
                         f"choose one of {', '.join(f for f in FILTERED if method in FILTERED_METHODS[f])}")
    n_eff, spec_scale = exponent, 1.0
    t = np.dtype(dtype).type
    with np.errstate(all="ignore"):
        N = _normalize(np.asarray(normal, dtype), t)
        T = _normalize(np.asarray(tangent, dtype), t)
        L = _normalize(np.asarray(light, dtype), t)
        V = _normalize(np.asarray(view, dtype), t)
        B = t(bitangent_sign) * np.cross(N, T)
        if matrix is not None:
            T, B = object_frame(N, T, bitangent_sign, matrix, dtype)
        H = _normalize(L + V, t)
        lit = _dot(N, L) > 0

        if method == "classic":
            n = np.asarray(texels.normal, dtype)
            Np = _normalize(n[..., 0:1] * T + n[..., 1:2] * B + n[..., 2:3] * N, t)
            cg, cq = _dot(Np, H), _dot(Np, L)
            if filtered == "toksvig":
                n_eff, spec_scale = toksvig(np.sqrt(_dot(n, n)), exponent, dtype)
        else:
            cos_dg = np.asarray(texels.cos, dtype)
            tilt = np.asarray(texels.tilt, dtype)
            if sine_dg == SINE_DG_FROM_MAP:
                sin_dg = np.asarray(texels.sin, dtype)
            else:
                sin_dg = sines.sin_from_cos(cos_dg, sine_dg, dtype)
            if method == "exact" and texels.scaled is not None:
                tilt, sin_dg = np.asarray(texels.scaled, dtype), t(1.0)
            cg = _perturb(method, _dot(N, H), H, T, B, cos_dg, sin_dg, tilt, sine_g, iso_sign, t)
            cq = _dot(N, L)
            if perturb_diffuse:
                cq = _perturb(method, cq, L, T, B, cos_dg, sin_dg, tilt, sine_g, iso_sign, t)
            if matrix is not None or filtered != "none":
                s_t = np.asarray(sin_dg, dtype)[..., None] * tilt  # the offset's tangent part
                # |m|: the filtered offset's length in the tangent frame
                m_len = np.sqrt(cos_dg * cos_dg + _dot(s_t, s_t))
                if matrix is not None:  # |N'| = |cos dg N + sin dg (dx T' + dy B')| is not 1
                    n_raw = cos_dg[..., None] * N + s_t[..., 0:1] * T + s_t[..., 1:2] * B
                    inv = t(1.0) / np.sqrt(_dot(n_raw, n_raw))
                else:
                    inv = t(1.0) / m_len
                cg = cg * inv
                if perturb_diffuse:
                    cq = cq * inv
                if filtered == "toksvig":
                    n_eff, spec_scale = toksvig(m_len, exponent, dtype)

        zero, one = t(0.0), t(1.0)
        spec = np.where(lit, spec_scale * np.power(np.clip(cg, zero, one),
                                                 np.asarray(n_eff, dtype)), zero)
        diff = np.where(lit, np.clip(cq, zero, one), zero)
    return Shading(cg, cq, spec, diff)


def _perturb(method, cos_a, A, T, B, cos_dg, sin_dg, tilt, sine_g, iso_sign, t):
    """Effective cosine between the perturbed normal and the unit vector A (H or L)."""
    d_dot_a = tilt[..., 0] * _dot(A, T) + tilt[..., 1] * _dot(A, B)
    if method == "exact":
        return cos_a * cos_dg + sin_dg * d_dot_a
    sin_a = sines.sin_from_cos(cos_a, sine_g, t)
    if method == "signed":
        sign = np.where(d_dot_a < 0, t(-1.0), t(1.0))
    else:
        sign = t(iso_sign)
    return angle_sum(cos_a, sin_a, cos_dg, sin_dg, sign)


def radiance(shading: Shading, *, light_color=(1.0, 1.0, 1.0), strength: float = 1.0,
             diffuse_color=(0.8, 0.8, 0.8), specular_color=(1.0, 1.0, 1.0),
             ambient: float = 0.0, ambient_color=(1.0, 1.0, 1.0), dtype=np.float32) -> np.ndarray:
    """RGB radiance (..., 3): ``ambient Ca kd + strength Lc (kd diffuse + ks specular)``.

    ``strength``: the lamp's scale at the point (``core.lamps.light_at``; may be an array)."""
    t = np.dtype(dtype).type
    lc = np.asarray(light_color, dtype) * np.asarray(strength, dtype)[..., None]
    kd = np.asarray(diffuse_color, dtype)
    ks = np.asarray(specular_color, dtype)
    d = np.asarray(shading.diffuse, dtype)[..., None]
    s = np.asarray(shading.specular, dtype)[..., None]
    return t(ambient) * np.asarray(ambient_color, dtype) * kd + lc * (kd * d + ks * s)
