"""The lobes as nodes: the offset map decoded (``pb_decode_offset``), the perturbed cosines
(``pb_perturb``), Toksvig's filtered exponent and the bump correction of the Lambert lobe
(``pb_bump_shadowing``), each mirroring ``osl/perturbed_brdf.osl``.

``b`` is the tree's builder (``node_group._Builder``); ``perturbed`` sets what the lighting stage
reads on it (``offset_len``, ``cos_np``)."""
from __future__ import annotations

import bpy

from ..core import brdf, contract
from .node_expr import E
from .node_spec import PREFIX, default
from .node_tree import finish, is_, new_group

def perturb(e: E, method, cos_a, A, T, B, cos_dg, sin_dg, dx, dy, sine_g, iso_sign, sine_of):
    """``pb_perturb`` for the generic group: the effective cosine between the perturbed normal
    and A (H or L), every method built and chosen by Mix nodes on the ``method`` and ``sine_g``
    selector sockets (a specialized tree builds its own: ``_perturbed_specialized``)."""
    d_dot_a = e.add(e.mul(dx, e.dot(A, T)), e.mul(dy, e.dot(A, B)))
    exact = e.add(e.mul(cos_a, cos_dg), e.mul(sin_dg, d_dot_a))
    signed = e.sub(1.0, e.mul(2.0, e.lt(d_dot_a, 0.0)))
    sign = e.select(is_(e, method, "Method", "signed"), signed, iso_sign)
    angle = e.add(e.mul(cos_a, cos_dg), e.mul(e.mul(sign, sine_of(cos_a, sine_g)), sin_dg))
    return e.select(is_(e, method, "Method", "exact"), exact, angle)


def perturb_group(sine: bpy.types.NodeTree) -> bpy.types.NodeTree:
    """``pb_perturb`` with every method, for the generic group."""
    ins = [("Method", "NodeSocketInt", default("Method")), ("CosA", "NodeSocketFloat", 1.0), ("A", "NodeSocketVector"),
           ("T", "NodeSocketVector"), ("B", "NodeSocketVector"), ("CosDg", "NodeSocketFloat", 1.0),
           ("SinDg", "NodeSocketFloat", 0.0), ("Dx", "NodeSocketFloat", 1.0), ("Dy", "NodeSocketFloat", 0.0),
           ("SineG", "NodeSocketInt", default("SineG")), ("IsoSign", "NodeSocketFloat", 1.0)]
    g, gi, go = new_group(f"{PREFIX}perturb", ins, [("Cos", "NodeSocketFloat")])
    e = E(g)

    def sine_of(c, method):
        return e.group(sine, "sin a", Cos=c, Method=method).outputs["Sine"]
    e.set(go["Cos"], perturb(e, gi["Method"], gi["CosA"], gi["A"], gi["T"], gi["B"], gi["CosDg"],
                              gi["SinDg"], gi["Dx"], gi["Dy"], gi["SineG"], gi["IsoSign"], sine_of))
    finish(g, e)
    return g


# ------------------------------------------------------------------------------- the BRDF

def decode(e: E, lay: contract.LayoutDecode, rgb, alpha, exact_sine):
    """``pb_decode_offset`` for one layout, as the generic group builds each: (cos dg, sin dg as
    the map gives it, dx, dy) from the separated channels ``rgb`` (a specialized tree decodes in
    fewer nodes: ``decode_specialized``)."""
    def ch(i):
        return alpha if i == contract.ALPHA_CHANNEL else rgb[i]
    cos_dg = e.clamp(e.sub(e.mul(2.0, ch(lay.cos)), 1.0) if lay.cos_signed else ch(lay.cos), -1.0, 1.0)
    if lay.tilt is None:
        dx, dy = 1.0, 0.0
    else:
        dx, dy = (e.sub(e.mul(2.0, ch(i)), 1.0) for i in lay.tilt)
    if lay.scaled:
        return cos_dg, e.sqrt(e.add(e.mul(dx, dx), e.mul(dy, dy))), dx, dy
    if lay.tilt is not None:
        length = e.max(e.sqrt(e.add(e.mul(dx, dx), e.mul(dy, dy))), 1e-12)
        dx, dy = e.div(dx, length), e.div(dy, length)
    return cos_dg, (ch(lay.sin) if lay.sin is not None else exact_sine(e.abs(cos_dg))), dx, dy


def perturbed(b, method, Nn, T, B, L, H):
    """(cos g', cos q', the shading normal) of the offset map; sets ``b.offset_len`` (a filtered
    map's |m|) and ``b.cos_np`` (N . N' for the bump correction)."""
    if b.spec is not None:
        return _perturbed_specialized(b, Nn, T, B, L, H)
    return _perturbed_generic(b, method, Nn, T, B, L, H)


def decode_specialized(e: E, lay: contract.LayoutDecode, color, alpha, exact_sine, want_sin: bool):
    """``pb_decode_offset`` for one layout in few nodes: (cos dg, sin dg as the map gives it or
    None, dx, dy), the colour's signed channels remapped by one Vector Math node and (dx, dy) as
    stored (a tilt layout's are made unit by the caller)."""
    signed = [i for i in (*(lay.tilt or ()), *((lay.cos,) if lay.cos_signed else ())) if i != contract.ALPHA_CHANNEL]
    if signed:
        color = e.vmuladd(color, tuple(2.0 if i in signed else 1.0 for i in range(3)),
                          tuple(-1.0 if i in signed else 0.0 for i in range(3)))
    rgb = e.xyz(color)

    def ch(i):
        return alpha if i == contract.ALPHA_CHANNEL else rgb[i]
    cos_dg = e.clamp_range(ch(lay.cos), -1.0, 1.0)
    if lay.tilt is None:
        dx, dy = 1.0, 0.0
    else:
        dx, dy = (e.muladd(alpha, 2.0, -1.0) if i == contract.ALPHA_CHANNEL else rgb[i] for i in lay.tilt)
    if not want_sin:
        return cos_dg, None, dx, dy
    if lay.scaled:
        return cos_dg, e.sqrt(e.muladd(dx, dx, e.mul(dy, dy))), dx, dy
    return cos_dg, (ch(lay.sin) if lay.sin is not None else exact_sine(cos_dg)), dx, dy


def _perturbed_specialized(b, Nn, T, B, L, H):
    """The offset map's lobes for one Spec, in as few nodes as the contract allows: the exact
    method as N' . A with N' = cos dg N + sin dg (dx T + dy B) (what ``pb_perturb``'s
    cos a cos dg + sin dg d . (A.T, A.B) expands to), a tilt made unit in the world where the
    frame is orthonormal (|dx T + dy B| = |(dx, dy)|), and a b + c in one node."""
    e, gi, spec = b.e, b.gi, b.spec
    method, lay = spec.method, contract.layout_decode(spec.layout)
    e.stage("Offset map: cos dg, sin dg, tilt")
    alpha = gi["OffsetMapAlpha"] if spec.uses("OffsetMapAlpha") else None
    from_map = spec.sine_dg == brdf.SINE_DG_FROM_MAP
    # the map's sine is needed when sin dg is read from it (or the scaled layout's
    # non-exact methods, which need sin dg itself)
    want = from_map and not (lay.scaled and method == "exact")
    cos_dg, sin_map, dx, dy = decode_specialized(e, lay, gi["OffsetMap"], alpha, lambda c: b.sine(c, "exact"), want)
    if from_map:
        sin_dg = sin_map
    else:
        sin_dg = b.sine(cos_dg, spec.sine_dg)
    # the frame is orthonormal unless the object is scaled unevenly; a filtered map's |m| is
    # measured in the tangent plane: there (dx, dy) is made unit as the contract does
    in_plane = spec.object_scale or spec.filtered != "none"
    if lay.tilt is not None and not lay.scaled and in_plane:
        inv_len = e.div(1.0, e.max(e.sqrt(e.muladd(dx, dx, e.mul(dy, dy))), 1e-12))
        dx, dy = e.mul(dx, inv_len), e.mul(dy, inv_len)
    tilt = T if lay.tilt is None else e.vadd(e.scale(T, dx), e.scale(B, dy))
    if lay.tilt is not None and not lay.scaled and not in_plane:
        tilt = e.normalize(tilt)
    sin_exact = 1.0 if lay.scaled else sin_dg  # a scaled tilt is sin dg d already

    e.stage("Perturbed angles: g (with H) and q (with L)")
    Nf = b.frame_normal
    n_raw = e.vadd(e.scale(Nf, cos_dg), tilt if lay.scaled else e.scale(tilt, sin_dg))
    iso = gi["IsotropicSign"] if spec.uses("IsotropicSign") else 1.0
    # the isotropic sign is one for the whole map: sign x sin dg once, for both angles
    sin_iso = sin_dg if isinstance(iso, float) or method != "isotropic" else e.mul(iso, sin_dg)

    def perturbed(A):
        if method == "exact":
            return e.dot(n_raw, A)
        cos_a = e.dot(Nf, A)
        sin_a = b.sine(cos_a, spec.sine_g)
        if method == "isotropic":
            return e.muladd(cos_a, cos_dg, e.mul(sin_a, sin_iso))
        sign = e.sub(1.0, e.mul(2.0, e.lt(e.dot(tilt, A), 0.0)))
        return e.muladd(cos_a, cos_dg, e.mul(e.mul(sign, sin_a), sin_dg))
    inv = None
    if spec.filtered != "none":  # a filtered map: |m| in the tangent frame, ``brdf.shade``
        tx, ty = (dx, dy) if lay.scaled else (e.mul(sin_exact, dx), e.mul(sin_exact, dy))
        b.offset_len = e.sqrt(e.muladd(cos_dg, cos_dg, e.muladd(tx, tx, e.mul(ty, ty))))
        inv = e.div(1.0, b.offset_len)
    if spec.object_scale:  # an unevenly scaled frame is not orthonormal: |N'| is not 1
        inv = e.div(1.0, e.length(n_raw))

    def unit(c):
        return c if inv is None else e.mul(c, inv)
    cg = unit(perturbed(H))
    if spec.perturb_diffuse:
        cq = unit(perturbed(L))
        # N . N' for the diffuse lobe's bump correction: cos dg, but for a scaled (skew) frame
        b.cos_np = cos_dg if inv is None else e.mul(e.dot(Nn, n_raw), inv)
    else:
        cq, b.cos_np = e.dot(Nf, L), 1.0
    return cg, cq, e.normalize(n_raw)


def _perturbed_generic(b, method, Nn, T, B, L, H):
    """The generic group's lobes: every layout, method and choice built, chosen by selectors."""
    e, gi = b.e, b.gi
    e.stage("Offset map: cos dg, sin dg, tilt")
    r, gch, bch = e.xyz(gi["OffsetMap"])
    alpha = gi["OffsetMapAlpha"]
    parts = None
    for lay in contract.layouts():
        d = decode(e, lay, (r, gch, bch), alpha, b.exact_sine) + (1.0 if lay.scaled else 0.0,)
        if parts is None:
            parts = list(d)
            continue
        here = is_(e, gi["Layout"], "Layout", lay.name)
        parts = [e.select(here, new, old) for new, old in zip(d, parts)]
    cos_dg, sin_map, dx, dy, scaled = parts
    sine_dg = gi["SineDg"]
    approx = b.sine(cos_dg, sine_dg)
    sin_dg = e.select(is_(e, sine_dg, "SineDg", brdf.SINE_DG_FROM_MAP), sin_map, approx)
    # a scaled layout's (dx, dy) already holds sin dg d: exact multiplies by nothing
    sin_exact = e.select(scaled, 1.0, sin_dg)
    sin_used = e.select(is_(e, method, "Method", "exact"), sin_exact, sin_dg)

    e.stage("Perturbed angles: g (with H) and q (with L)")
    args = dict(T=T, B=B, CosDg=cos_dg, SinDg=sin_used, Dx=dx, Dy=dy, SineG=gi["SineG"],
                IsoSign=gi["IsotropicSign"])

    def perturbed(cos_a, A):
        return e.group(b.perturb, "g" if A is H else "q", Method=method, CosA=cos_a, A=A,
                       **args).outputs["Cos"]
    Nf = b.frame_normal
    n_raw = e.vadd(e.scale(Nf, cos_dg), e.scale(e.vadd(e.scale(T, dx), e.scale(B, dy)), sin_exact))
    # a filtered map: |m| in the tangent frame (``brdf.shade``); an unevenly scaled frame is
    # not orthonormal: N' is no longer of unit length
    filtered = gi["Filtered"]
    tx, ty = e.mul(sin_exact, dx), e.mul(sin_exact, dy)
    b.offset_len = e.sqrt(e.add(e.mul(cos_dg, cos_dg), e.add(e.mul(tx, tx), e.mul(ty, ty))))
    inv = e.select(is_(e, filtered, "Filtered", "none"), 1.0, e.div(1.0, b.offset_len))
    inv = e.select(gi["ObjectScale"], e.div(1.0, e.length(n_raw)), inv)

    def unit(c):
        return e.mul(c, inv)
    cg = unit(perturbed(e.dot(Nf, H), H))
    cq0 = e.dot(Nf, L)
    diffuse = gi["PerturbDiffuse"]
    # N . N' for the diffuse lobe's bump correction
    cos_np = e.mul(e.dot(Nn, n_raw), inv)
    cq, b.cos_np = e.select(diffuse, unit(perturbed(cq0, L)), cq0), e.select(diffuse, cos_np, 1.0)
    return cg, cq, e.normalize(n_raw)


def toksvig(b, method, classic_only):
    """(the exponent, the specular's scale or None): Toksvig's from the filtered normal's
    length where ``Filtered`` asks (``brdf.toksvig``), else the Exponent as it is."""
    e, gi = b.e, b.gi
    filtered = b.choice("Filtered", "filtered")
    if filtered in ("none", "renormalize"):
        return gi["Exponent"], None
    if classic_only:
        length = b.classic_len
    elif b.spec is not None or isinstance(b.classic_len, float):
        length = b.offset_len
    else:  # the generic group: classic's length or the offset's, by Method
        length = e.select(is_(e, method, "Method", "classic"), b.classic_len, b.offset_len)
    if isinstance(length, float):
        return gi["Exponent"], None
    n = gi["Exponent"]
    m = e.min(length, 1.0)
    n_eff = e.mul(e.div(m, e.add(m, e.mul(n, e.sub(1.0, m)))), n)
    scale = e.div(e.add(1.0, n_eff), e.add(1.0, n))
    if filtered != "toksvig":  # the selector
        is_t = is_(e, filtered, "Filtered", "toksvig")
        return e.select(is_t, n_eff, n), e.select(is_t, scale, 1.0)
    return n_eff, scale


def bump_shadowing(e, kind, cos_nl, cos_np, cos_pl):
    """``pb_bump_shadowing`` (core.lamps.bump_shadowing) for a named kind or the selector.
    The edge cases need no branch here: a2 = 0 gives 1, and cos i = 0 is unlit anyway."""
    if isinstance(cos_np, float) and cos_np == 1.0:
        return 1.0

    def ggx():
        cos_i, cos_d = e.abs(cos_nl), e.abs(cos_np)
        a2 = e.clamp01(e.mul(e.sub(e.div(1.0, e.mul(cos_d, cos_d)), 1.0), 0.125))
        ci2 = e.mul(cos_i, cos_i)
        tan2 = e.div(e.sub(1.0, ci2), ci2)
        return e.div(2.0, e.add(1.0, e.sqrt(e.add(1.0, e.mul(a2, tan2)))))

    def chiang():
        g = e.clamp01(e.div(cos_nl, e.mul(cos_pl, cos_np)))  # 0 / 0 is 0 in a Math node
        g2 = e.mul(g, g)
        return e.sub(e.add(g, g2), e.mul(g2, g))
    if isinstance(kind, str):
        return ggx() if kind == "ggx" else chiang()
    out = e.select(is_(e, kind, "BumpCorrection", "chiang"), chiang(), 1.0)
    return e.select(is_(e, kind, "BumpCorrection", "ggx"), ggx(), out)
