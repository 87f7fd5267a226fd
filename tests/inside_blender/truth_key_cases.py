"""The truth's cache key (``harness.digest.scene_parts``) for ``tests/test_truth_cache.py``: the
disk scene built twice in different folders, then one input changed at a time."""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np


def changes() -> dict:
    """The key of the built scene's truth, of the same built elsewhere, and after each change."""
    from perturbed_brdf.harness import cache, digest, scene_build as sb, scenes

    def build(folder):
        h = sb.build(scenes.SCENES["disk"], Path(folder), resolution=(32, 24), samples=2, threads=1, map_size=32)
        return h, sb.add_truth(h, 20.0)

    def key(h, mat):
        return cache.key(digest.scene_parts(h["scene"], mat))
    out = {}
    with tempfile.TemporaryDirectory() as a, tempfile.TemporaryDirectory() as b:
        h, mat = build(a)
        out["base"] = key(h, mat)
        h, mat = build(b)
        out["rebuilt_elsewhere"] = key(h, mat)
        out["exponent_node"] = key(h, sb.add_truth(h, 200.0))
        script = next(n.script for n in mat.node_tree.nodes if getattr(n, "script", None) is not None)
        text = script.as_string()
        script.from_string(text + "\n// a comment\n")
        out["shader_text"] = key(h, mat)
        script.from_string(text)
        assert key(h, mat) == out["rebuilt_elsewhere"]
        img = h["normal_packed"]
        px = np.empty(len(img.pixels), np.float32)
        img.pixels.foreach_get(px)
        px[0] += 0.01
        img.pixels.foreach_set(px)
        out["normal_map_texel"] = key(h, mat)
        px[0] -= 0.01
        img.pixels.foreach_set(px)
        lamp = next(o for o in h["scene"].objects if o.type == "LIGHT")
        lamp.data.energy *= 1.5
        out["lamp_energy"] = key(h, mat)
        lamp.data.energy /= 1.5
        h["scene"].camera.data.lens += 1
        out["camera_lens"] = key(h, mat)
        h["scene"].camera.data.lens -= 1
        h["scene"].render.resolution_x += 2
        out["resolution"] = key(h, mat)
    return out
