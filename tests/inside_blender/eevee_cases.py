"""EEVEE checks for ``tests/test_eevee.py``: the filter-aware variants against their unfiltered
forms, rendered in EEVEE, with the maps read by Closest (no filtering) and by Linear (mip-mapped)."""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

#: (name, method, sine_dg, layout, filtered, the unfiltered form's name)
CASES = (("plain", "exact", "map", "cos_dxdy", "none", None),
         ("renormalize", "exact", "map", "cos_dxdy", "renormalize", "plain"),
         ("toksvig", "exact", "map", "cos_dxdy", "toksvig", "plain"),
         ("classic", "classic", "exact", None, "none", None),
         ("classic toksvig", "classic", "exact", None, "toksvig", "classic"))


def closest_and_linear(resolution=(96, 72), map_size=128) -> dict:
    """Max abs difference of each filter-aware variant from its unfiltered form in EEVEE (one
    sample), Closest and Linear, on the disk scene (minified: several texels a pixel)."""
    from perturbed_brdf.blender import filtering
    from perturbed_brdf.harness import scene as sc, scene_build as sb, scenes
    out = {"closest": {}, "linear": {}}
    with tempfile.TemporaryDirectory() as tmp:
        h = sb.build(scenes.SCENES["disk"], Path(tmp), resolution=resolution, samples=1, threads=2, map_size=map_size)
        mats = {name: sb.add_variant(h, name, method, "exact", sdg, 200.0, layout, backend="nodes", filtered=f)
                for name, method, sdg, layout, f, _ in CASES}
        out["footprint"] = filtering.texels_per_pixel(h["object"], h["scene"], h["maps"]["cos_dxdy"])
        for interp in ("Closest", "Linear"):
            renders = {}
            for name, *_ in CASES:
                for n in mats[name].node_tree.nodes:
                    if n.bl_idname == "ShaderNodeTexImage":
                        n.interpolation = interp
                sb.use(h, mats[name], False, "eevee")
                renders[name] = sc.render(h["scene"]).astype(np.float64)
            for name, *_, plain in CASES:
                if plain:
                    d = np.abs(renders[name] - renders[plain])
                    out[interp.lower()][name] = {"max_abs": float(d.max()), "mean_abs": float(d.mean()),
                                                 "mean": float(renders[name].mean())}
    return out
