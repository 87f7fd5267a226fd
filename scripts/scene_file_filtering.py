"""The scene file's EEVEE finding (docs/scene_file.md, "In EEVEE"): classic against exact/map
as node twins, rendered in EEVEE and in Cycles SVM, with the converter's Linear map reads and
with every map node set to Closest. Prints one line per engine and interpolation.

    .venv/bin/python examples/scene_file.py --out out/scene/scene.blend
    .venv/bin/python scripts/scene_file_filtering.py out/scene/scene.blend [--work out/filtering]

About 40 s under software GL (two processes: Linear, then Closest).
"""
import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

PAIR = ("classic", "exact/map")


def measure(blend: str, work: Path, closest: bool) -> dict:
    """In this (bpy) process: the twins of ``PAIR`` made from ``blend``, rendered at 320x240 and
    16 samples in Cycles SVM and EEVEE; per engine the whole image's classic-against-exact/map
    figures."""
    import bpy
    import numpy as np
    from perturbed_brdf.blender import runtime
    from perturbed_brdf.core import imageio
    from perturbed_brdf.harness import metrics, scene_file as sf
    from perturbed_brdf.jobs.runner import plan
    runtime.setup()
    bpy.ops.wm.open_mainfile(filepath=blend)
    sf.ensure_registered()
    scene = bpy.context.scene
    rec = sf.convert_all(scene, [v for v in plan(["exact"], ["exact"]) if v["name"] in PAIR], work / "maps", "eevee")
    if closest:
        for m in bpy.data.materials:
            for node in (m.node_tree.nodes if m.node_tree and sf.VARIANT in m else ()):
                if node.bl_idname == "ShaderNodeTexImage":
                    node.interpolation = "Closest"
    sf.prepare(scene, resolution=(320, 240), samples=16, threads=2)
    scene.cycles.shading_system, scene.eevee.taa_render_samples = False, 16
    out = {}
    for engine in ("CYCLES", runtime.eevee_engine()):
        scene.render.engine = engine
        imgs = []
        for name in PAIR:
            sf.show(scene, rec["twins"][name])
            scene.render.filepath = str(work / f"{engine}_{name.replace('/', '_')}_{int(closest)}.exr")
            bpy.ops.render.render(write_still=True)
            imgs.append(imageio.read_image(scene.render.filepath)[0][..., :3].astype(np.float64))
        psnr = metrics.psnr(*imgs)
        out[engine] = {"psnr_db": round(psnr, 1) if np.isfinite(psnr) else None,
                       "share_over_0.01": round(float((np.abs(imgs[0] - imgs[1]).max(axis=-1) > 0.01).mean()), 4)}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("blend", help="the example scene (examples/scene_file.py)")
    ap.add_argument("--work", type=Path, default=None,
                    help="where the maps and renders go (default: a temporary folder)")
    ap.add_argument("--one", choices=("linear", "closest"), help=argparse.SUPPRESS)  # the bpy child's mode
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = a.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        if a.one:
            print("RESULT " + json.dumps(measure(str(Path(a.blend).resolve()), work, a.one == "closest")))
            return 0
        for mode in ("linear", "closest"):  # one process each: a converted scene is not reset
            p = subprocess.run([sys.executable, __file__, a.blend, "--work", str(work / mode), "--one", mode],
                               capture_output=True, text=True)
            line = next((x for x in p.stdout.splitlines() if x.startswith("RESULT ")), None)
            if p.returncode or line is None:
                print(f"scene_file_filtering: the {mode} run failed:\n{p.stderr[-2000:]}", file=sys.stderr)
                return 1
            for engine, r in json.loads(line[7:]).items():
                print(f"{mode:8s} {engine:20s} classic vs exact/map: {r['psnr_db']} dB, "
                      f"{100 * r['share_over_0.01']:.2f} % of pixels more than 0.01 off")
    return 0


if __name__ == "__main__":
    sys.exit(main())
