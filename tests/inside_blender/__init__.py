"""Code the tests run inside a bpy process (``conftest.run_bpy`` puts ``tests/`` on its path):
real modules, so linters and editors see them, instead of code in strings."""
