"""How far EEVEE's classic normal mapping moves when its normal map is the same texels in float:
the scene file's classic twins rendered in EEVEE twice, first reading each artist's 8-bit normal
map as it is, then a float copy of the same pixels (every image node feeding a normal, Non-Color
only); per material the display errors of the second render against the first (p99 levels, the
share more than one level off), as the file shows them. Why: a float offset map can equal
classic no better than classic on a float normal map equals classic on the 8-bit one.

    .venv/bin/python examples/scene_file.py --out out/scene/scene.blend
    .venv/bin/python scripts/eevee_texture_precision.py out/scene/scene.blend

About 40 s under software GL.
"""
import sys
from pathlib import Path

from scene_file_run import measured

CLASSIC = {"name": "classic", "method": "classic", "sine_g": "exact", "sine_dg": "exact"}


def _feeds_a_normal(node) -> bool:
    return any(link.to_node.bl_idname == "ShaderNodeNormalMap" or "Normal" in link.to_socket.name
               for out in node.outputs for link in out.links)


def _float_copies(materials) -> list[str]:
    """Every 8-bit Non-Color image that feeds a normal in ``materials`` replaced by a float copy
    of its pixels (32-bit, the same colour space); returns the materials changed."""
    import bpy
    import numpy as np
    changed = []
    for mat in materials:
        for n in mat.node_tree.nodes:
            img = getattr(n, "image", None)
            if n.bl_idname != "ShaderNodeTexImage" or img is None or img.is_float \
                    or img.colorspace_settings.name != "Non-Color" or not _feeds_a_normal(n):
                continue
            w, h = img.size
            copy = bpy.data.images.new(f"{img.name} (float)", w, h, alpha=True, float_buffer=True)
            copy.colorspace_settings.name = img.colorspace_settings.name
            copy.use_half_precision = False
            copy.pixels.foreach_set(np.asarray(img.pixels[:], dtype=np.float32))
            n.image = copy
            changed.append(mat.name)
    return changed


def measure(blend: str, work: Path) -> dict:
    """In this (bpy) process: material -> the float copy's display errors against the 8-bit read."""
    import bpy
    from perturbed_brdf.blender import runtime
    from perturbed_brdf.harness import attribution, scene_file as sf
    runtime.setup()
    bpy.ops.wm.open_mainfile(filepath=blend)
    sf.ensure_registered()
    scene = bpy.context.scene
    rec = sf.convert_all(scene, [CLASSIC], work / "maps", "eevee")
    if rec["failed"]:
        raise RuntimeError(f"conversion failed: {rec['failed']}")
    sf.prepare(scene, resolution=(320, 240), samples=16, threads=2)
    scene.eevee.taa_render_samples = 16
    view = sf.file_view(scene)
    names = sf.material_ids(scene, work / "ids.exr")
    ids = attribution.read_ids(work / "ids.exr")
    scene.render.engine = runtime.eevee_engine()
    twins = rec["twins"]["classic"]
    sf.show(scene, twins)

    def render(tag):
        from perturbed_brdf.core import imageio
        path = work / f"{tag}.exr"
        scene.render.filepath = str(path)
        bpy.ops.render.render(write_still=True)
        sf.save_display(scene, view, path.with_suffix(".png"))
        return imageio.read_image(path)[0][..., :3], attribution.read_levels(path.with_suffix(".png"))
    lin_a, disp_a = render("byte")
    changed = _float_copies([bpy.data.materials[t] for t in twins.values()])
    lin_b, disp_b = render("float")
    per = attribution.per_material(lin_a, lin_b, ids, names, set(rec["converted"]), (disp_a, disp_b))
    return {m: dict(r.get("display") or {}, changed=twins.get(m) in changed)
            for m, r in per.items()}


def main() -> int:
    r = measured(__doc__, measure)
    for m, d in r.items():
        if not d.get("changed"):
            print(f"{m:24s} reads no 8-bit normal map")
            continue
        print(f"{m:24s} classic on a float copy against the 8-bit normal map: p99 {d['levels_p99']} levels, "
              f"{100 * d['share_over_1_level']:.1f} % of pixels more than one level off")
    return 0


if __name__ == "__main__":
    sys.exit(main())
