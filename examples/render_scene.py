"""Render one built-in comparison scene with one variant, through the add-on, to a PNG.

    .venv/bin/python examples/render_scene.py --scene disk --method exact --out out/disk_exact.png
    .venv/bin/python examples/render_scene.py --scene grazing --method isotropic --sine heron2

The scenes are defined in perturbed_brdf/harness/scenes.py (disk with concentric relief and a
sun, sphere with bumps and a point lamp, tiled plane at a grazing angle); the maps are baked
and the material built by the add-on's own operators (perturbed_brdf/harness/scene_build.py).
"""
import argparse
import tempfile
from pathlib import Path

from perturbed_brdf.blender import runtime  # noqa: F401 - bpy's paths first
import bpy

from perturbed_brdf.harness import scene_build
from perturbed_brdf.core import sines
from perturbed_brdf.harness import scenes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", choices=list(scenes.SCENES), default="disk")
    ap.add_argument("--method", choices=["classic", "isotropic", "signed", "exact", "native"], default="exact")
    ap.add_argument("--sine", choices=list(sines.SINE_NAMES) + ["map"], default="exact",
                    help="sine approximation (for exact: of sin dg; 'map' reads it from the map)")
    ap.add_argument("--exponent", type=float, default=None)
    ap.add_argument("--size", type=int, nargs=2, default=(480, 360))
    ap.add_argument("--out", default="out/scene.png")
    a = ap.parse_args()
    spec = scenes.SCENES[a.scene]
    e = a.exponent or spec.exponents[0]
    with tempfile.TemporaryDirectory() as tmp:
        h = scene_build.build(spec, Path(tmp), resolution=tuple(a.size), samples=16, threads=2)
        if a.method == "native":
            mat = scene_build.add_native(h, "native", e)
        else:
            sine_g = "exact" if a.method == "exact" else a.sine
            mat = scene_build.add_variant(h, a.method, a.method, sine_g, a.sine, e)
        scene_build.use(h, mat, native=a.method == "native")
        scene = h["scene"]
        scene.render.image_settings.file_format = "PNG"
        scene.render.image_settings.color_depth = "8"
        scene.render.filepath = str(Path(a.out).resolve())
        bpy.ops.render.render(write_still=True)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
