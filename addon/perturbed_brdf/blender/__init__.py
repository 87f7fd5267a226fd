"""The bpy layer: Blender quirks (``runtime``), material and scene builders, operators, panels.

Imported only inside a bpy process (Blender itself or the pip ``bpy`` module).
"""
