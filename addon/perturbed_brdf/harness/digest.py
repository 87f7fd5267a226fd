"""What a render depends on, as plain values for a cache key (``harness.cache.key``).

A render's image is a function of the scene as built (every object's transform, mesh and
data, the world, the render and Cycles settings), the material's nodes, drivers, images'
bytes and shader text, the Blender version, and the code that built it. ``scene_parts``
gathers all of that from the live scene (``harness.cache.source_parts`` hashes the code).
"""
from __future__ import annotations

import hashlib

import bpy

#: Properties that say nothing of the image: where it is written, which seed a round sets
#: (the caller keys its seeds), identities.
_NOT_INPUTS = {"rna_type", "session_uid", "filepath", "seed", "name_full", "is_evaluated", "original",
               "bytecode", "bytecode_hash"}  # a script node's compiled form names its temporary file


def rna_values(struct) -> dict:
    """Every plain property (numbers, flags, enums, strings, arrays) of an RNA struct."""
    out = {}
    for prop in struct.bl_rna.properties:
        if prop.type in ("POINTER", "COLLECTION") or prop.identifier in _NOT_INPUTS:
            continue
        try:
            v = getattr(struct, prop.identifier)
        except (AttributeError, RuntimeError):
            continue
        if prop.type == "ENUM" and getattr(prop, "is_enum_flag", False):
            v = sorted(v)
        elif hasattr(v, "__len__") and not isinstance(v, str):
            v = [list(x) if hasattr(x, "__len__") else x for x in v]
        out[prop.identifier] = v if isinstance(v, (str, int, float, bool, list)) or v is None else repr(v)
    return out


def _image(img) -> dict:
    """An image's pixels as Blender reads them (a file's header holds its date: not an input)."""
    if img is None:
        return {}
    import numpy as np
    px = np.empty(len(img.pixels), np.float32)
    img.pixels.foreach_get(px)
    return {"name": img.name, "colorspace": img.colorspace_settings.name, "alpha": img.alpha_mode,
            "size": list(img.size), "interpolation": getattr(img, "interpolation", None),
            "pixels": hashlib.sha256(px.tobytes()).hexdigest()}


def _drivers(idb) -> list:
    ad = getattr(idb, "animation_data", None)
    if not ad:
        return []
    return [[f.data_path, f.array_index, f.driver.expression,
             [[v.name, v.type, [[t.id.name if t.id else None, t.data_path, t.transform_type] for t in v.targets]]
              for v in f.driver.variables]] for f in ad.drivers]


def node_tree(tree, seen=None) -> dict:
    """Nodes (settings, input values, images, scripts, groups) and links of a node tree."""
    seen = set() if seen is None else seen
    nodes = {}
    for n in tree.nodes:
        d = {"type": n.bl_idname, "settings": rna_values(n),
             "inputs": [[s.identifier, list(s.default_value) if hasattr(getattr(s, "default_value", 0), "__len__")
                         else getattr(s, "default_value", None)] for s in n.inputs]}
        if getattr(n, "image", None) is not None:
            d["image"] = _image(n.image)
        if getattr(n, "script", None) is not None:
            d["script"] = hashlib.sha256(n.script.as_string().encode()).hexdigest()
        if getattr(n, "object", None) is not None:
            d["object"] = n.object.name
        if getattr(n, "node_tree", None) is not None and n.node_tree.name not in seen:
            seen.add(n.node_tree.name)
            d["group"] = node_tree(n.node_tree, seen)
        nodes[n.name] = d
    links = sorted([l.from_node.name, l.from_socket.identifier, l.to_node.name, l.to_socket.identifier]
                   for l in tree.links)
    return {"nodes": nodes, "links": links, "drivers": _drivers(tree)}


def _mesh(me) -> dict:
    """A mesh's vertices and its faces with their corners' UVs and smoothness, in a canonical
    order: Blender's own primitives build their faces in parallel, in an order that changes from
    process to process."""
    import numpy as np
    co = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    loops = np.empty(len(me.loops), np.int32)
    me.loops.foreach_get("vertex_index", loops)
    uvs = []
    for layer in me.uv_layers:
        uv = np.empty(len(layer.data) * 2, np.float32)
        layer.data.foreach_get("uv", uv)
        uvs.append(uv.reshape(-1, 2))
    faces = sorted((p.use_smooth, tuple(sorted((int(loops[i]),) + tuple(float(x) for u in uvs for x in u[i])
                                                for i in p.loop_indices))) for p in me.polygons)
    h = hashlib.sha256(co.tobytes())
    h.update(repr([layer.name for layer in me.uv_layers]).encode() + repr(faces).encode())
    return {"geometry": h.hexdigest()}


def scene_parts(scene, material) -> dict:
    """The scene's objects, world, render, Cycles and colour settings, and ``material`` (the one
    the render shows) with its nodes and drivers, as plain values."""
    objects = {}
    for ob in scene.objects:
        d = {"type": ob.type, "matrix": [list(r) for r in ob.matrix_world], "hide_render": ob.hide_render,
             "visible_shadow": getattr(ob, "visible_shadow", True), "modifiers": [rna_values(m) for m in ob.modifiers]}
        if ob.type in ("LIGHT", "CAMERA"):
            d["data"] = rna_values(ob.data)
            if ob.type == "LIGHT" and ob.data.node_tree:
                d["nodes"] = node_tree(ob.data.node_tree)
        elif ob.type == "MESH":
            d["data"] = _mesh(ob.data)
        objects[ob.name] = d
    world = scene.world
    return {"objects": objects, "camera": scene.camera.name if scene.camera else None,
            "world": ({"color": list(world.color), "nodes": node_tree(world.node_tree) if world.node_tree else None}
                      if world else None),
            "render": rna_values(scene.render), "cycles": rna_values(scene.cycles),
            "view": rna_values(scene.view_settings), "display": scene.display_settings.display_device,
            "material": {"name": material.name, "nodes": node_tree(material.node_tree), "drivers": _drivers(material)},
            "blender": bpy.app.version_string}
