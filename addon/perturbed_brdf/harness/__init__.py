"""Test and benchmark scaffolding: scenes, checks, metrics and the timing protocol.

Used by ``jobs``, ``reports`` and the tests; never by the add-on itself, so the extension zip
leaves this whole folder out (``blender_manifest.toml``). It may import ``core`` and
``blender``; nothing in those imports it.
"""
