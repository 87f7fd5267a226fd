"""Headless reports (numpy, matplotlib, a C compiler); never imported by the Blender add-on."""
