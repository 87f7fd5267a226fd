"""Inside Blender, for tests/test_readme_commands.py: what the walkthrough's saved file holds."""
import json

import bpy

RECORD = "perturbed_brdf"  # the material's record (blender/material.py), read as a farm would: no add-on


def lamps_of(path: str) -> dict:
    """Each Perturbed BRDF material in the .blend at ``path`` and the lamps its record says are wired."""
    bpy.ops.wm.open_mainfile(filepath=path)
    return {m.name: json.loads(m[RECORD])["lamps"] for m in bpy.data.materials if RECORD in m.keys()}
