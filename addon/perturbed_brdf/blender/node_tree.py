"""Node-group plumbing the builders share: a new group with its sockets, the group's layout,
its node count, and the test of a selector input."""
from __future__ import annotations

import bpy

from ..core import contract
from .node_expr import E

def new_group(name: str, inputs, outputs) -> tuple[bpy.types.NodeTree, dict, dict]:
    old = bpy.data.node_groups.get(name)
    g = bpy.data.node_groups.new(name, "ShaderNodeTree")
    if old is not None:  # the materials that use the old group use the new one
        old.user_remap(g)
        bpy.data.node_groups.remove(old)
        g.name = name
    for n, t, *d in inputs:
        s = g.interface.new_socket(n, in_out="INPUT", socket_type=t)
        if d:
            s.default_value = d[0]
    for n, t in outputs:
        g.interface.new_socket(n, in_out="OUTPUT", socket_type=t)
    gi = g.nodes.new("NodeGroupInput")
    go = g.nodes.new("NodeGroupOutput")
    return g, gi.outputs, go.inputs


def finish(g: bpy.types.NodeTree, e: E) -> None:
    gi = next(n for n in g.nodes if n.bl_idname == "NodeGroupInput")
    go = next(n for n in g.nodes if n.bl_idname == "NodeGroupOutput")
    gi.location = (-E.COL * 1.5, 0)
    go.location = ((max(e._col.values(), default=0) + 2) * E.COL, 0)


def layout_frames(g: bpy.types.NodeTree) -> None:
    """Stack the frames' contents vertically so stages read top to bottom."""
    frames = [n for n in g.nodes if n.bl_idname == "NodeFrame"]
    y = 0.0
    for f in frames:
        kids = [n for n in g.nodes if n.parent == f]
        if not kids:
            continue
        top = max(n.location[1] for n in kids)
        bottom = min(n.location[1] for n in kids)
        for n in kids:
            n.location = (n.location[0], n.location[1] - top + y)
        y -= (top - bottom) + 400.0


def node_count(tree: bpy.types.NodeTree) -> int:
    """Nodes a render evaluates at most: the tree's, with each group instance's counted in."""
    n = 0
    for node in tree.nodes:
        if node.bl_idname == "ShaderNodeGroup" and node.node_tree is not None:
            n += node_count(node.node_tree)
        elif node.bl_idname not in ("NodeFrame", "NodeGroupInput", "NodeGroupOutput", "NodeReroute"):
            n += 1
    return n


def is_(e: E, sock, selector: str, name: str):
    """1 where the selector input ``sock`` holds ``name``."""
    return e.eq(sock, contract.value(selector, name))
