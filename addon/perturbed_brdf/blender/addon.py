"""Registration: class tuples in order, and a clean unregister (register again works)."""
from __future__ import annotations

import bpy

from . import operators, panels, props

CLASSES = props.CLASSES + operators.CLASSES + panels.CLASSES


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    props.register()


def unregister() -> None:
    props.unregister()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
