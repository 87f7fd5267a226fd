"""Display levels of a scene file's twins against a reference row, per material, in the engine
the scene is set to (bpy): what an artist sees of the difference, as ``compare --scene-file``
attributes it (``attribution.per_material``)."""
from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np

from ..core import imageio
from . import attribution, scene_file as sf


def material_ids(scene, work: Path) -> tuple[dict[int, str], np.ndarray]:
    """(number -> material name, the id image) of the scene's camera view (``sf.material_ids``)."""
    names = sf.material_ids(scene, work / "ids.exr")
    return names, attribution.read_ids(work / "ids.exr")


def against(scene, rows: dict[str, dict[str, str]], reference: str, converted, ids, work: Path,
            tag: str) -> dict[str, dict]:
    """Every row of ``rows`` (name -> its twins, as ``sf.show`` takes them) rendered in the
    scene's engine; per row but ``reference``, per material in ``converted``, its display errors
    against the reference's render (``attribution.per_material``'s ``display``). ``ids`` from
    ``material_ids``; renders go to ``work`` as ``TAG_ROW.exr`` and ``.png``."""
    view = sf.file_view(scene)
    lin, disp = {}, {}
    for row, twins in rows.items():
        sf.show(scene, twins)
        path = work / f"{tag}_{row}.exr"
        scene.render.filepath = str(path)
        bpy.ops.render.render(write_still=True)
        lin[row] = imageio.read_image(path)[0][..., :3].astype(np.float64)
        sf.save_display(scene, view, path.with_suffix(".png"))
        disp[row] = attribution.read_levels(path.with_suffix(".png"))
    names, id_image = ids
    out = {}
    for row in rows:
        if row != reference:
            per = attribution.per_material(lin[reference], lin[row], id_image, names, set(converted),
                                           (disp[reference], disp[row]))
            out[row] = {m: r.get("display") for m, r in per.items()}
    return out
