"""The sines as nodes, each from the core's own table of its method (``sines.SINE_METHODS``):
inline in a specialized tree, or one group a method and a switch for the generic group."""
from __future__ import annotations

import bpy
import numpy as np

from ..core import contract, sines
from .node_expr import E
from .node_spec import PREFIX, default
from .node_tree import finish, new_group

def lut_image(t: sines.Lut) -> bpy.types.Image:
    name = f"{PREFIX}sine LUT {t.samples}"
    img = bpy.data.images.get(name)
    vals = t.table(np.float32)
    if img is None or tuple(img.size) != (len(vals), 1):
        if img is not None:
            bpy.data.images.remove(img)
        img = bpy.data.images.new(name, len(vals), 1, alpha=False, float_buffer=True)
    px = np.zeros((len(vals), 4), np.float32)
    px[:, 0] = vals
    px[:, 3] = 1.0
    img.colorspace_settings.name = "Non-Color"
    img.pixels.foreach_set(px.ravel())
    img.pack()
    return img


def one_minus_square(e: E, a):
    """(1 - a)(1 + a) as (1 - a) a + (1 - a): the core's cancellation-free 1 - a^2
    (``sines._one_minus_sq``) in two nodes."""
    d = e.sub(1.0, a)
    return e.muladd(d, a, d)


def sine_body(e: E, m: sines.SineMethod, a):
    """Nodes computing sin from the conditioned cosine ``a``, from the method's table."""
    t = m.table
    if isinstance(t, sines.PiecewiseCubic):
        x = a if t.variable == "c" else e.sub(1.0, a)
        k = list(t.coeffs[-1]) + [t.centres[-1]]
        for i in range(len(t.upper) - 1, -1, -1):  # first range with t <= upper wins
            inside = e.le(x, t.upper[i])
            row = list(t.coeffs[i]) + [t.centres[i]]
            k = [e.select(inside, r, kk) if not (isinstance(kk, float) and kk == r) else r
                 for r, kk in zip(row, k)]
        u = e.sub(x, k[4])
        return e.add(e.mul(e.add(e.mul(e.add(e.mul(k[0], u), k[1]), u), k[2]), u), k[3])
    if isinstance(t, sines.RangedSeed):
        s = one_minus_square(e, a)
        c0, c1 = t.seeds[0]
        for i, lower in enumerate(t.lower):  # ranges ascending: the last s >= lower wins
            above = e.ge(s, lower)
            c0, c1 = e.select(above, t.seeds[i + 1][0], c0), e.select(above, t.seeds[i + 1][1], c1)
        x = e.add(c0, e.mul(c1, s))
        if t.iteration == "heron":
            for _ in range(t.steps):
                x = e.mul(e.add(x, e.div(s, x)), 0.5)
            return x
        h = e.mul(0.5, s)
        for _ in range(t.steps):
            x = e.mul(x, e.sub(1.5, e.mul(h, e.mul(x, x))))
        return e.mul(s, x)
    if isinstance(t, sines.Lut):
        img = lut_image(t)
        x = e.mul(a, float(t.samples - 1))
        i = e.floor(x)
        f = e.sub(x, i)
        n = len(t.table())
        reads = []
        for k in (0.0, 1.0):
            u = e.div(e.add(i, k + 0.5), float(n))
            tex = e.node("ShaderNodeTexImage", f"LUT[i + {int(k)}]", interpolation="Closest", extension="EXTEND")
            tex.image = img
            e.set(tex.inputs["Vector"], e.vec(u, 0.5, 0.0))
            e.place(tex)
            reads.append(e.xyz(tex.outputs["Color"])[0])
        t0, t1 = reads
        return e.add(t0, e.mul(f, e.sub(t1, t0)))
    if m.name == "exact":
        return e.sqrt(one_minus_square(e, a))
    if m.name == "heron4":
        s = one_minus_square(e, a)
        x1 = e.add(0.125, e.mul(2.0, s))
        x1sq = e.mul(x1, x1)
        r1 = e.add(x1sq, s)
        r2 = e.mul(x1sq, s)
        r1sq = e.mul(r1, r1)
        r3 = e.add(r1sq, e.mul(4.0, r2))
        num = e.add(e.mul(e.mul(r3, r3), 0.125), e.mul(e.mul(2.0, r2), r1sq))
        return e.div(num, e.mul(e.mul(x1, r1), r3))
    raise ValueError(f"sine method {m.name!r} has no node form")


def sine_group(m: sines.SineMethod) -> bpy.types.NodeTree:
    g, gi, go = new_group(f"{PREFIX}sine {m.name}", [("A", "NodeSocketFloat", 0.0)], [("Sine", "NodeSocketFloat")])
    e = E(g)
    go["Sine"].default_value = 0.0
    e.set(go["Sine"], sine_body(e, m, gi["A"]))
    finish(g, e)
    g.description = f"{m.name} ({m.source}): {m.summary}. Input A = min(|cos|, 1)."
    return g


def sine_switch_group(members: dict) -> bpy.types.NodeTree:
    """sin(arccos(|c|)) by method index, like ``pb_sin_from_cos``."""
    g, gi, go = new_group(f"{PREFIX}sine", [("Cos", "NodeSocketFloat", 1.0), ("Method", "NodeSocketInt", default("SineG"))],
                           [("Sine", "NodeSocketFloat")])
    e = E(g)
    a = e.min(e.abs(gi["Cos"]), 1.0)
    out = None
    for m in sines.SINE_METHODS:
        v = e.group(members[m.name], m.name, A=a).outputs["Sine"]
        out = v if out is None else e.select(e.eq(gi["Method"], contract.value("SineG", m.name)), v, out)
    e.set(go["Sine"], out)
    finish(g, e)
    return g
