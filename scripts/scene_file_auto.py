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
    from perturbed_brdf.blender import material, runtime
    from perturbed_brdf.harness import scene_file as sf, scene_file_levels as levels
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
                      for k in ("layout", "filtered", "filtered_reason", "interpolation", "chosen_sine_g",
                                "chosen_sine_dg")}
                  for m, t in rec["twins"]["auto"].items()} for b, rec in recs.items()}
    sf.prepare(scene, resolution=(320, 240), samples=16, threads=2)
    scene.eevee.taa_render_samples = 16
    ids = levels.material_ids(scene, work)
    out = {"chosen": chosen}
    for label, engine, backend in (("Cycles SVM", "CYCLES", "eevee"), ("EEVEE", runtime.eevee_engine(), "eevee"),
                                   ("Cycles OSL", "CYCLES", "cycles")):
        rec = recs[backend]
        scene.render.engine = engine
        scene.cycles.shading_system = label == "Cycles OSL"
        rows = {row["name"]: rec["twins"][row["name"]] for row in ROWS}
        out[label] = levels.against(scene, rows, "classic", rec["converted"], ids, work,
                                    label.replace(" ", "_"))["auto"]
    return out


def main() -> int:
    r = measured(__doc__, measure)
    for backend, by in r["chosen"].items():
        for m, c in by.items():
            print(f"{m} ({'OSL' if backend == 'cycles' else 'nodes'}): auto chose layout {c['layout']}, "
                  f"filtered {c['filtered']} ({c['filtered_reason']}); reads {c['interpolation']}")
    for engine in (k for k in r if k != "chosen"):
        for m, d in r[engine].items():
            if d:
                print(f"{engine:20s} {m:24s} auto against classic: p99 {d['levels_p99']} levels, "
                      f"{100 * d['share_over_1_level']:.1f} % of pixels more than one level off")
    return 0


if __name__ == "__main__":
    sys.exit(main())
