"""perturbed_brdf: relief imitation by perturbing the BRDF angle (Romaniuk & Romaniuk, 2014).

The package is importable without Blender: ``perturbed_brdf.core`` is numpy only. The Blender
side (``perturbed_brdf.blender``) is imported only inside a bpy process.
"""
__version__ = "0.1.0"


def register() -> None:
    """Blender extension entry point (the Blender side is imported only here)."""
    from .blender import addon
    addon.register()


def unregister() -> None:
    from .blender import addon
    addon.unregister()
