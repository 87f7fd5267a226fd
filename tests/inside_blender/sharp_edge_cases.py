"""A map with sharp edges, as real assets have: a checkerboard of two tilts 20 degrees apart,
seen straight down at 8x magnification (a Linear read blends two unlike texels across each edge)
and at 8x minification (a mip-map or a Linear read blends many). Classic normal mapping against
the exact method with the Filtered choice Auto makes (Create Material, Filtered: Auto), and with
the choice made before maps were judged (the map's neighbours unknown), in Cycles SVM and EEVEE."""
from __future__ import annotations

import dataclasses
import math
import tempfile
from pathlib import Path

import numpy as np

#: (map texels, render width): 32 texels at 138 px is 8 px a texel, 1024 at 69 px 8 texels a pixel
SIZES = {"magnified": (32, 4, 138), "minified": (1024, 8, 69)}
EXPONENT = 50.0


def checker(size: int, cell: int, apart_deg: float = 20.0) -> np.ndarray:
    """An OpenGL normal map (0..1) of two tilts ``apart_deg`` apart about the y axis."""
    t = math.radians(apart_deg / 2)
    yy, xx = np.mgrid[0:size, 0:size]
    s = np.where((yy // cell + xx // cell) % 2 == 0, 1.0, -1.0)
    n = np.stack([s * math.sin(t), np.zeros((size, size)), np.full((size, size), math.cos(t))], axis=-1)
    return ((n + 1) / 2).astype(np.float32)


def renders(case: str, engines: list[str]) -> dict:
    """Per engine: display errors against classic of Auto's choice and of the unjudged one, the
    choices, the footprint and the map's neighbours."""
    import bpy
    from perturbed_brdf.blender import baking, filtering, material
    from perturbed_brdf.core import choice, imageio
    from perturbed_brdf.harness import metrics, scene_build as sb, scenes
    size, cell, width = SIZES[case]
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        src = tmp / "checker_normal.exr"
        imageio.write_image(src, checker(size, cell))
        spec = dataclasses.replace(scenes.user_scene(str(src), "normal"), camera_location=(0.0, 0.0, 3.0),
                                   camera_rotation_deg=(0.0, 0.0, 0.0), lens_mm=50.0,
                                   lamp=scenes.Lamp("SUN", 1.4, rotation_deg=(0.0, 20.0, 0.0)))
        h = sb.build(spec, tmp, resolution=(width, width), samples=1, threads=2)
        out["footprint"] = filtering.texels_per_pixel(h["object"], h["scene"], h["maps"]["cos_dxdy"])
        out["neighbours"] = baking.map_neighbours(h["maps"]["cos_dxdy"])
        auto = sb.add_variant(h, "auto", "exact", "exact", "map", EXPONENT, "cos_dxdy", backend="nodes",
                              filtered=choice.AUTO)
        import json
        out["auto"] = json.loads(auto[material.RECORD])["filtered"]
        unjudged, _ = choice.choose_filtered("exact", max_texels_per_pixel=out["footprint"]["max_texels_per_pixel"],
                                             exponent=EXPONENT)
        out["unjudged"] = unjudged
        mats = {"classic": sb.add_variant(h, "classic", "classic", "exact", "exact", EXPONENT, backend="nodes"),
                "auto": auto,
                "unjudged": sb.add_variant(h, "unjudged", "exact", "exact", "map", EXPONENT, "cos_dxdy",
                                           backend="nodes", filtered=unjudged)}
        for engine in engines:
            imgs = {}
            for k, mat in mats.items():
                sb.use(h, mat, False, engine, True)
                sb.set_engine(h["scene"], engine, 1)
                h["scene"].render.filepath = str(tmp / f"{engine}_{k}.exr")
                bpy.ops.render.render(write_still=True)
                imgs[k] = imageio.read_image(h["scene"].render.filepath)[0][..., :3].astype(np.float64)
            ref8 = metrics.to_8bit(imgs["classic"])
            out[engine] = {k: metrics.display_errors(metrics.levels_off(ref8, metrics.to_8bit(imgs[k])))
                           for k in ("auto", "unjudged")}
            # the cells' contrast in classic: highlights on some, not on the others
            out[engine]["span"] = float(np.percentile(ref8, 95) - np.percentile(ref8, 5))
    return out
