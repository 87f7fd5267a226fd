"""Headless jobs behind the ``perturbed-brdf`` subcommands (no bpy unless a job renders)."""
