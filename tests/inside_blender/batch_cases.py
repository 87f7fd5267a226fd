"""Inside Blender, for tests/test_batch.py: what a converted file holds, to compare a batch's
output with the serial command's."""
import hashlib

import bpy

from inside_blender.convert_cases import snapshot


def contents(path: str) -> dict:
    """Every material's node tree (``convert_cases.snapshot``) and every image's packed bytes
    (SHA-256) in the .blend at ``path``; the image's file path is where the maps were put, which
    the two runs choose differently, so it is left out."""
    bpy.ops.wm.open_mainfile(filepath=path)
    mats = {m.name: snapshot(m) for m in bpy.data.materials if m.use_nodes and m.node_tree}
    images = {i.name: hashlib.sha256(i.packed_file.data).hexdigest() if i.packed_file else None
              for i in bpy.data.images if i.source == "FILE"}
    return {"materials": mats, "images": images}
