"""Numeric core of perturbed_brdf: numpy only, never imports bpy.

Every formula of the project has its single definition here; the OSL shader and the
node-group builder are generated from, or checked pixel by pixel against, these modules.
"""
