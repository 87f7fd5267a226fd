"""A small expression builder: arithmetic on node sockets, written like the OSL it mirrors.

``E(tree)`` creates Math / Vector Math / Mix nodes for each operation; operands are node
sockets or Python numbers (which become the nodes' default values, not extra nodes). Nodes are
placed in columns by their depth in the graph and can be put into a frame per stage, so a
generated group stays readable.
"""
from __future__ import annotations

from collections import defaultdict

import bpy

class E:
    """Builds nodes into ``tree``; every method returns an output socket."""

    COL, ROW = 200.0, 110.0

    def __init__(self, tree: bpy.types.NodeTree):
        self.tree = tree
        self.frame = None
        self._col: dict[str, int] = {}
        self._rows: dict[int, int] = defaultdict(int)

    # ---- plumbing
    def stage(self, label: str) -> None:
        """Put the nodes that follow into a new labelled frame."""
        f = self.tree.nodes.new("NodeFrame")
        f.label = label
        f.label_size = 16
        self.frame = f

    def node(self, idname: str, label: str | None = None, **props) -> bpy.types.Node:
        n = self.tree.nodes.new(idname)
        for k, v in props.items():
            setattr(n, k, v)
        if label:
            n.label = label
        if self.frame is not None:
            n.parent = self.frame
        self._col[n.name] = 0
        return n

    def place(self, n: bpy.types.Node, col: int | None = None) -> None:
        c = col if col is not None else self._col.get(n.name, 0)
        self._col[n.name] = c
        n.location = (c * self.COL, -self._rows[c] * self.ROW)
        self._rows[c] += 1

    def set(self, sock: bpy.types.NodeSocket, v) -> None:
        if isinstance(v, bpy.types.NodeSocket):
            self.tree.links.new(v, sock)
            self._col[sock.node.name] = max(self._col.get(sock.node.name, 0), self._col.get(v.node.name, 0) + 1)
        elif isinstance(v, (tuple, list)):
            sock.default_value = tuple(v)
        else:
            sock.default_value = float(v)

    def _op(self, idname: str, op: str | None, args, label=None, out=0, **props):
        n = self.node(idname, label, **props)
        if op:
            n.operation = op
        inputs = [s for s in n.inputs if s.enabled]
        for s, a in zip(inputs, args):
            self.set(s, a)
        self.place(n)
        outs = [s for s in n.outputs if s.enabled]
        return outs[out]

    # ---- scalar
    def math(self, op: str, *args, label=None):
        return self._op("ShaderNodeMath", op, args, label)

    def add(self, a, b): return self.math("ADD", a, b)
    def sub(self, a, b): return self.math("SUBTRACT", a, b)
    def mul(self, a, b): return self.math("MULTIPLY", a, b)
    def div(self, a, b): return self.math("DIVIDE", a, b)
    def sqrt(self, a): return self.math("SQRT", a)
    def abs(self, a): return self.math("ABSOLUTE", a)
    def min(self, a, b): return self.math("MINIMUM", a, b)
    def max(self, a, b): return self.math("MAXIMUM", a, b)
    def floor(self, a): return self.math("FLOOR", a)
    def pow(self, a, b): return self.math("POWER", a, b)
    def cos(self, a): return self.math("COSINE", a)

    def muladd(self, a, b, c):
        """a * b + c in one node."""
        return self.math("MULTIPLY_ADD", a, b, c)

    def clamp(self, a, lo, hi):
        """max(min(a, hi), lo): two Math nodes (fminf, fmaxf: a NaN becomes hi)."""
        return self.max(self.min(a, hi), lo)

    def clamp_range(self, a, lo, hi):
        """clamp(a, lo, hi) in one Clamp node (the same for finite a; a NaN becomes lo)."""
        n = self.node("ShaderNodeClamp", clamp_type="MINMAX")
        for s, v in zip(n.inputs, (a, lo, hi)):
            self.set(s, v)
        self.place(n)
        return n.outputs["Result"]

    def clamp01(self, a):
        """clamp(a, 0, 1) in one node: a Math node's own clamp (one SVM instruction, not two)."""
        return self._op("ShaderNodeMath", "MAXIMUM", (a, 0.0), use_clamp=True)

    def lt(self, a, b):
        """1 where a < b, else 0."""
        return self.math("LESS_THAN", a, b)

    def gt(self, a, b):
        return self.math("GREATER_THAN", a, b)

    def ge(self, a, b):
        return self.sub(1.0, self.lt(a, b))

    def le(self, a, b):
        return self.sub(1.0, self.gt(a, b))

    def eq(self, a, k: float):
        """1 where the integer-valued ``a`` equals ``k``."""
        return self.math("COMPARE", a, k, 0.5)

    def select(self, cond, if_true, if_false):
        """``cond ? if_true : if_false`` for cond in {0, 1}: exact for finite operands, and
        folded away by Cycles when cond is a constant."""
        return self._mix("FLOAT", cond, if_false, if_true)

    def _mix(self, kind: str, fac, a, b):
        n = self.node("ShaderNodeMix", data_type=kind, clamp_factor=True)
        if kind == "VECTOR":
            n.factor_mode = "UNIFORM"
        suffix = {"FLOAT": "Float", "VECTOR": "Vector", "RGBA": "Color"}[kind]
        by_id = {s.identifier: s for s in n.inputs}
        self.set(by_id["Factor_Float"], fac)
        self.set(by_id[f"A_{suffix}"], a)
        self.set(by_id[f"B_{suffix}"], b)
        self.place(n)
        return next(s for s in n.outputs if s.identifier == f"Result_{suffix}")

    def vselect(self, cond, if_true, if_false):
        return self._mix("VECTOR", cond, if_false, if_true)

    # ---- vector
    def vmath(self, op: str, *args, label=None):
        return self._op("ShaderNodeVectorMath", op, args, label)

    def vadd(self, a, b): return self.vmath("ADD", a, b)
    def vsub(self, a, b): return self.vmath("SUBTRACT", a, b)
    def dot(self, a, b): return self.vmath("DOT_PRODUCT", a, b)
    def cross(self, a, b): return self.vmath("CROSS_PRODUCT", a, b)
    def normalize(self, a): return self.vmath("NORMALIZE", a)
    def length(self, a): return self.vmath("LENGTH", a)
    def vmul(self, a, b): return self.vmath("MULTIPLY", a, b)

    def vmuladd(self, a, b, c):
        """a * b + c per component, in one Vector Math node."""
        return self.vmath("MULTIPLY_ADD", a, b, c)

    def scale(self, v, s):
        n = self.node("ShaderNodeVectorMath", operation="SCALE")
        self.set(n.inputs[0], v)
        self.set(n.inputs["Scale"], s)
        self.place(n)
        return n.outputs["Vector"]

    def xyz(self, v):
        n = self.node("ShaderNodeSeparateXYZ")
        self.set(n.inputs[0], v)
        self.place(n)
        return n.outputs["X"], n.outputs["Y"], n.outputs["Z"]

    def vec(self, x, y, z):
        n = self.node("ShaderNodeCombineXYZ")
        for s, v in zip(n.inputs, (x, y, z)):
            self.set(s, v)
        self.place(n)
        return n.outputs["Vector"]

    def group(self, tree: bpy.types.NodeTree, label: str | None = None, **inputs):
        """An instance of another node group; returns the node (outputs by name)."""
        n = self.node("ShaderNodeGroup", label)
        n.node_tree = tree
        for k, v in inputs.items():
            self.set(n.inputs[k], v)
        self.place(n)
        return n
