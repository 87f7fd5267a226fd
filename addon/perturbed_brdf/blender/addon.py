"""Registration: class tuples in order, and a clean unregister (register again works).

In the pip ``bpy`` module a process that exits with these classes still registered segfaults
(4.2) or hangs forever (4.5) after Python's shutdown, so ``register`` there also unregisters
at exit; ``unregister`` is harmless when nothing is registered.
"""
from __future__ import annotations

import atexit

import bpy

from . import lamp_sync, operators, panels, props, runtime

CLASSES = props.CLASSES + operators.CLASSES + panels.CLASSES
_registered = False


def register() -> None:
    global _registered
    if _registered:
        return
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    props.register()
    panels.register_menus()
    lamp_sync.register()
    _registered = True
    if runtime.is_pip_module():
        atexit.unregister(unregister)  # once, however often register is called
        atexit.register(unregister)


def unregister() -> None:
    global _registered
    if not _registered:
        return
    _registered = False
    lamp_sync.unregister()
    panels.unregister_menus()
    props.unregister()
    for cls in reversed(CLASSES):
        if getattr(cls, "is_registered", True):
            bpy.utils.unregister_class(cls)
