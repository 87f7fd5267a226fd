"""Inside Blender, for tests/test_batch.py: what a converted file holds, to compare a batch's
output with the serial command's."""
import hashlib

import bpy

from inside_blender.convert_cases import snapshot


def contents(path: str) -> dict:
    """Every material's node tree (``convert_cases.snapshot``) and every image's packed bytes
    (SHA-256) in the .blend at ``path``; the image's file path is where the maps were put, which
    the two runs choose differently, so it is left out."""
    bpy.ops.wm.open_mainfile(filepath=path)
    mats = {m.name: snapshot(m) for m in bpy.data.materials if m.use_nodes and m.node_tree}
    images = {i.name: hashlib.sha256(i.packed_file.data).hexdigest() if i.packed_file else None
              for i in bpy.data.images if i.source == "FILE"}
    return {"materials": mats, "images": images}


def with_dependencies(folder: str, normal_map: str) -> None:
    """``folder/main.blend``: a plane whose material reads ``nm.png`` beside it through a Normal
    Map node (what convert converts), and a second plane with a material linked from
    ``folder/lib.blend``, which reads ``lib_tex.png``. Both images are external, relative."""
    import shutil
    from pathlib import Path
    d = Path(folder)
    shutil.copy(normal_map, d / "nm.png")
    shutil.copy(normal_map, d / "lib_tex.png")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    lib_mat = bpy.data.materials.new("LibMat")
    lib_mat.use_nodes = True
    tex = lib_mat.node_tree.nodes.new("ShaderNodeTexImage")
    tex.image = bpy.data.images.load(str(d / "lib_tex.png"))
    lib_mat.node_tree.links.new(tex.outputs["Color"], lib_mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    lib_mat.use_fake_user = True
    bpy.ops.wm.save_as_mainfile(filepath=str(d / "lib.blend"), relative_remap=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    with bpy.data.libraries.load(str(d / "lib.blend"), link=True, relative=True) as (_src, dst):
        dst.materials = ["LibMat"]
    mat = bpy.data.materials.new("Relief")
    mat.use_nodes = True
    nt = mat.node_tree
    img = nt.nodes.new("ShaderNodeTexImage")
    img.image = bpy.data.images.load(str(d / "nm.png"))
    img.image.colorspace_settings.name = "Non-Color"
    nmap = nt.nodes.new("ShaderNodeNormalMap")
    nt.links.new(img.outputs["Color"], nmap.inputs["Color"])
    nt.links.new(nmap.outputs["Normal"], nt.nodes["Principled BSDF"].inputs["Normal"])
    for name, m, x in (("Plane", mat, 0.0), ("Linked", bpy.data.materials["LibMat"], 3.0)):
        bpy.ops.mesh.primitive_plane_add(location=(x, 0, 0))
        ob = bpy.context.object
        ob.name = name
        ob.data.materials.append(m)
    bpy.ops.wm.save_as_mainfile(filepath=str(d / "main.blend"), relative_remap=True)
