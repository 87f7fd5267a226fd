"""Auto's choice on a scene file, as an artist's Convert Materials makes it: every material
converted twice, classic and exact with every choice Auto (the sines, the default layout and the
Filtered choice, which judges the map's neighbours, the camera's footprint and the artist's
interpolation), rendered at 320x240 and 16 samples: the node twins in Cycles SVM and in EEVEE,
the OSL twins in Cycles OSL; per material the display errors of Auto's twin against classic's
(p99 levels, the share more than one level off), as the file shows them. One line per engine
and material.

    .venv/bin/python examples/scene_file.py --out out/scene/scene.blend [--model MODEL.glb]
    .venv/bin/python scripts/scene_file_auto.py out/scene/scene.blend

About a minute under software GL.
"""
import json
import sys
from pathlib import Path

from scene_file_run import measured

ROWS = ({"name": "classic", "method": "classic", "sine_g": "exact", "sine_dg": "exact"},
        {"name": "auto", "method": "exact", "sine_g": "AUTO", "sine_dg": "AUTO", "layout": "cos_dxdy",
         "filtered": "AUTO"})


def measure(blend: str, work: Path) -> dict:
    """In this (bpy) process: the file's twins of ``ROWS``, each engine's per-material errors of
    auto against classic, and the choices auto made (from the twins' records)."""
    import bpy
    import numpy as np
    from perturbed_brdf.blender import material, runtime
    from perturbed_brdf.core import imageio
    from perturbed_brdf.harness import attribution, scene_file as sf
    runtime.setup()
    bpy.ops.wm.open_mainfile(filepath=blend)
    sf.ensure_registered()
    scene = bpy.context.scene
    recs = {}
    for backend in ("eevee", "cycles"):  # node twins, then OSL twins, each from the originals
        sf.show(scene, {})
        recs[backend] = sf.convert_all(scene, list(ROWS), work / f"maps_{backend}", backend)
        if recs[backend]["failed"]:
            raise RuntimeError(f"conversion failed: {recs[backend]['failed']}")
    chosen = {b: {m: {k: json.loads(bpy.data.materials[t][material.RECORD]).get(k)
                      for k in ("filtered", "filtered_reason", "interpolation", "chosen_sine_g", "chosen_sine_dg")}
                  for m, t in rec["twins"]["auto"].items()} for b, rec in recs.items()}
    sf.prepare(scene, resolution=(320, 240), samples=16, threads=2)
    scene.eevee.taa_render_samples = 16
    view = sf.file_view(scene)
    names = sf.material_ids(scene, work / "ids.exr")
    ids = attribution.read_ids(work / "ids.exr")
    out = {"chosen": chosen}
    for label, engine, backend in (("Cycles SVM", "CYCLES", "eevee"), ("EEVEE", runtime.eevee_engine(), "eevee"),
                                   ("Cycles OSL", "CYCLES", "cycles")):
        rec = recs[backend]
        scene.render.engine = engine
        scene.cycles.shading_system = label == "Cycles OSL"
        lin, disp = [], []
        for row in ROWS:
            sf.show(scene, rec["twins"][row["name"]])
            path = work / f"{label.replace(' ', '_')}_{row['name']}.exr"
            scene.render.filepath = str(path)
            bpy.ops.render.render(write_still=True)
            lin.append(imageio.read_image(path)[0][..., :3].astype(np.float64))
            sf.save_display(scene, view, path.with_suffix(".png"))
            disp.append(attribution.read_levels(path.with_suffix(".png")))
        per = attribution.per_material(lin[0], lin[1], ids, names, set(rec["converted"]), (disp[0], disp[1]))
        out[label] = {m: r.get("display") for m, r in per.items()}
    return out


def main() -> int:
    r = measured(__doc__, measure)
    for backend, by in r["chosen"].items():
        for m, c in by.items():
            print(f"{m} ({'OSL' if backend == 'cycles' else 'nodes'}): auto chose filtered {c['filtered']} "
                  f"({c['filtered_reason']}); reads {c['interpolation']}")
    for engine in (k for k in r if k != "chosen"):
        for m, d in r[engine].items():
            if d:
                print(f"{engine:20s} {m:24s} auto against classic: p99 {d['levels_p99']} levels, "
                      f"{100 * d['share_over_1_level']:.1f} % of pixels more than one level off")
    return 0


if __name__ == "__main__":
    sys.exit(main())
