"""Reading a material's node graph: what feeds a socket.

The question Blender's glTF exporter answers before it writes a material (glTF-Blender-IO's
``search_node_tree``): follow a link upstream through reroutes and muted nodes to the node
that really produces the value, and tell a link from a constant. Ours answers only what
Convert Materials asks; node groups are *not* entered here (a group's output socket is a fine
thing to link from, and a normal map hidden inside one is reported, not guessed at).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import bpy


@dataclass(frozen=True)
class Source:
    """What feeds an input: ``socket`` (an output socket, after reroutes and muted nodes) or,
    when nothing is linked, the input's own ``value``."""

    socket: Any = None
    value: Any = None

    @property
    def node(self):
        return self.socket.node if self.socket is not None else None

    @property
    def linked(self) -> bool:
        return self.socket is not None


def _passes_through(node) -> bool:
    return node.bl_idname == "NodeReroute" or node.mute


def source(sock: bpy.types.NodeSocket, _depth: int = 0) -> Source:
    """What feeds the input ``sock`` (see ``Source``); a link from a reroute or a muted node
    is followed to that node's (first linked, or first) input."""
    links = [link for link in sock.links if link.is_valid and not link.is_muted] if sock.is_linked else []
    if not links:
        value = getattr(sock, "default_value", None)
        if value is not None and not isinstance(value, (int, float, bool, str)):
            value = tuple(value)
        return Source(value=value)
    out = links[0].from_socket
    node = out.node
    if _passes_through(node) and _depth < 256:
        if node.bl_idname == "NodeReroute":
            return source(node.inputs[0], _depth + 1)
        # a muted node passes on the input its internal link names (none: it gives nothing)
        through = next((lk.from_socket for lk in node.internal_links if lk.to_socket == out), None)
        return source(through, _depth + 1) if through is not None else Source(value=None)
    return Source(socket=out)


def surface_output(tree: bpy.types.NodeTree):
    """The Material Output that renders (the active one; else the first), or None."""
    outs = [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"]
    active = [n for n in outs if n.is_active_output]
    return (active or outs or [None])[0]
