"""How far the scene's camera minifies a material's map: what ``core.choice.choose_filtered`` reads."""
from __future__ import annotations

import bpy
import numpy as np

from ..core import footprint


def texels_per_pixel(ob: bpy.types.Object, scene: bpy.types.Scene, image: bpy.types.Image | None) -> dict:
    """``core.footprint.summary`` of the object's map in the scene camera's view (``points`` 0
    with no camera, no UV map or nothing in view)."""
    cam = scene.camera
    if cam is None or image is None or ob.type != "MESH" or not ob.data.uv_layers:
        return footprint.summary(np.zeros(0))
    r = scene.render
    W, H = int(r.resolution_x * r.resolution_percentage / 100), int(r.resolution_y * r.resolution_percentage / 100)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    proj = cam.calc_matrix_camera(depsgraph, x=W, y=H, scale_x=r.pixel_aspect_x, scale_y=r.pixel_aspect_y)
    vp = np.array(proj @ cam.matrix_world.inverted())
    ev = ob.evaluated_get(depsgraph)
    me = ev.to_mesh()
    try:
        me.calc_loop_triangles()
        n = len(me.loop_triangles)
        loops = np.empty(n * 3, np.int32)
        me.loop_triangles.foreach_get("loops", loops)
        verts = np.empty(n * 3, np.int32)
        me.loop_triangles.foreach_get("vertices", verts)
        co = np.empty(len(me.vertices) * 3, np.float32)
        me.vertices.foreach_get("co", co)
        uv_layer = next((u for u in me.uv_layers if u.active_render), me.uv_layers.active)
        uv = np.empty(len(me.loops) * 2, np.float32)
        uv_layer.data.foreach_get("uv", uv)
    finally:
        ev.to_mesh_clear()
    mw = np.array(ob.matrix_world)
    world = co.reshape(-1, 3) @ mw[:3, :3].T + mw[:3, 3]
    size = tuple(image.size) if image.size[0] else (1, 1)
    rho = footprint.texels_per_pixel(world[verts].reshape(n, 3, 3), uv.reshape(-1, 2)[loops].reshape(n, 3, 2),
                                     vp, (W, H), size)
    return footprint.summary(rho)
