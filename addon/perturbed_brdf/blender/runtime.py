"""The one home of the bpy / OSL quirks.

* ``oslquery`` (which Cycles' script-node update imports) and bpy's own ``OpenImageIO`` live in
  bpy's bundled ``python/lib/python3.X/site-packages`` (4.5 and 5.0; 4.2 has no such folder:
  no OpenImageIO, and Cycles builds script-node sockets in C++), which the pip ``bpy`` module
  does not put on ``sys.path``. A second OpenImageIO (the PyPI wheel) in the same process
  breaks oslquery, so that folder must come *first*, before anything imports OpenImageIO.
  ``setup()`` does this; call it right after ``import bpy`` in every bpy process. Where no
  OpenImageIO can be imported (Blender 4.2), ``setup()`` gives ``core.imageio`` Blender's own
  image datablocks as its I/O (``blender.image_io``).
* Version quirks: EEVEE's engine id (``eevee_engine()``); lamp exposure and colour temperature
  (4.5 on, ``light_has()``); Cycles' bump-map correction of Lambert (``bump_correction()``); a process that exits with add-on
  classes registered segfaults (4.2) or hangs (4.5) in the pip module, so ``addon.register``
  unregisters at exit there (``is_pip_module()``). From 4.5, a one-thread render keeps an idle
  scheduler worker spinning on a second core unless bpy was imported pinned to one core
  (``bpy_import``, bpy-free, since it must run before this module's import).
* A script node in internal mode compiles its Text datablock from a temporary file, so the
  text must be self-contained (``core.osl_source.shader_source`` inlines the headers).
* With OSL, Image Texture nodes on *file* images go through OpenImageIO's texture system,
  which mip-maps them by ray differentials (even with Closest interpolation): under
  minification an offset map and a normal map are then filtered differently. Packed (and
  generated) images go through Cycles' own image manager, unfiltered, like SVM. The add-on
  packs maps by default (``pack_map``); the comparison scenes pack them too.
* In Cycles' OSL, ``I`` points to the viewer (the OSL spec has it reversed), and the screen
  derivatives of P are negated on back faces.
* ``_cycles.osl_compile`` writes its errors to the C stdout/stderr; ``compile_osl`` captures
  them so that callers can report them (and tests can require that there are none).
"""
from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import bpy


def bundled_site_packages() -> Path:
    """bpy's own site-packages (oslquery, OpenImageIO; 3.0.19.x in 4.5, 3.0.9.x in 5.0).

    The path may not exist: Blender 4.2 bundles no Python modules."""
    v = sys.version_info
    return Path(bpy.utils.resource_path("LOCAL")) / "python" / "lib" / f"python{v.major}.{v.minor}" / "site-packages"


def setup() -> None:
    """Make oslquery importable and bpy's OpenImageIO the one that loads. Idempotent."""
    sp = bundled_site_packages()
    if sp.is_dir():
        p = str(sp)
        if p in sys.path:
            sys.path.remove(p)
        sys.path.insert(0, p)
    oiio = sys.modules.get("OpenImageIO")
    if oiio is not None and sp.is_dir() and not str(getattr(oiio, "__file__", "")).startswith(str(sp)):
        raise RuntimeError("OpenImageIO was imported before perturbed_brdf.blender.runtime.setup(); "
                           "a second OpenImageIO in a bpy process breaks Cycles' oslquery")
    from ..core import imageio
    if not imageio.has_openimageio():
        from . import image_io
        imageio.set_fallback(image_io.BACKEND)


def eevee_engine() -> str:
    """EEVEE's ``render.engine`` id: ``BLENDER_EEVEE_NEXT`` in 4.2 to 4.5, ``BLENDER_EEVEE`` from 5.0."""
    return "BLENDER_EEVEE" if bpy.app.version >= (5, 0, 0) else "BLENDER_EEVEE_NEXT"


def eevee_render(scene, samples: int, shadows: bool = True) -> None:
    """EEVEE at ``samples`` (its anti-aliasing samples), its shadows on or off, and ray tracing
    and ambient occlusion off where this Blender has them: the compared materials use neither,
    and under software GL they cost seconds a frame. The node materials take EEVEE's shadows
    through their EEVEE output (``eevee_shadow``)."""
    ee = scene.eevee
    ee.taa_render_samples = samples
    for prop, on in (("use_shadows", shadows), ("use_raytracing", False), ("use_gtao", False),
                     ("use_volumetric_shadows", False)):
        if hasattr(ee, prop):
            setattr(ee, prop, on)


def is_pip_module() -> bool:
    """True in the pip ``bpy`` module (Python is the host), False inside the Blender application.

    ``bpy.app.module`` exists from 4.3; before that the module has an empty ``binary_path``."""
    module = getattr(bpy.app, "module", None)
    return bool(module) if module is not None else not bpy.app.binary_path


@contextlib.contextmanager
def _captured_fds():
    """Capture what C code writes to fds 1 and 2 (Python's sys.stdout is not enough)."""
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = [os.dup(1), os.dup(2)]
        log: list[str] = []
        try:
            os.dup2(tmp.fileno(), 1)
            os.dup2(tmp.fileno(), 2)
            yield log
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            tmp.seek(0)
            log.append(tmp.read().decode("utf-8", "replace"))


def save_copy(path: Path, compress: bool = True) -> None:
    """Save the open file as a copy at ``path`` (no .blend1 beside it), without Blender's
    ``Saved copy as "…"`` line: the caller names the file it meant (the copy is often a hidden
    temporary, renamed into place after)."""
    bpy.context.preferences.filepaths.save_version = 0
    try:
        with _captured_fds() as log:
            bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True, compress=compress)
    except RuntimeError:  # what Blender said (captured by then), in one line
        raise OSError(f"{path}: cannot be saved ({' '.join(log[0].split()) or 'Blender gave no reason'})") from None


@dataclass
class Compiled:
    ok: bool
    bytecode: str
    log: str  # everything the compiler printed (empty on a clean compile)


def compile_osl(source: str) -> Compiled:
    """Compile OSL source text with Cycles' own compiler (``_cycles.osl_compile``)."""
    import _cycles
    with tempfile.TemporaryDirectory(prefix="pb_osl_") as d:
        src, oso = Path(d) / "shader.osl", Path(d) / "shader.oso"
        src.write_text(source + "\n", encoding="utf-8")
        with _captured_fds() as log:
            ok = bool(_cycles.osl_compile(str(src), str(oso)))
        code = oso.read_text(encoding="utf-8") if ok and oso.is_file() else ""
    return Compiled(ok and bool(code), code, log[0].strip())


class ScriptError(RuntimeError):
    """The OSL script node could not be compiled or got no sockets."""


def script_node(tree: bpy.types.NodeTree, source: str, text_name: str,
                name: str = "Perturbed BRDF") -> bpy.types.Node:
    """A script node in internal mode running ``source`` (one self-contained text).

    The Text datablock ``text_name`` is created or overwritten; the node's sockets come from
    Cycles' own update (``cycles.osl.update_script_node``), run here so that it works headless.
    """
    setup()
    text = bpy.data.texts.get(text_name) or bpy.data.texts.new(text_name)
    if text.as_string() != source:
        text.from_string(source)
    node = tree.nodes.new("ShaderNodeScript")
    node.name = node.label = name
    set_script(node, text)
    return node


def set_script(node: bpy.types.Node, text: bpy.types.Text) -> None:
    """Point a script node at ``text`` (internal mode) and compile it (``update_script``). The
    assignments run the scene's render engine's update too (Cycles compiles there as well), so
    they run inside ``_own_tempdir``."""
    with _own_tempdir():
        node.mode = "INTERNAL"
        node.script = text
    update_script(node)


@contextlib.contextmanager
def _own_tempdir():
    """``tempfile``'s folder pointed at one of ours for the call, removed after it: Cycles'
    ``update_script_node`` leaves in it the .oso it compiles an internal script to (it removes
    only an external script's; 138 kB a material, 850 files in one suite run)."""
    with tempfile.TemporaryDirectory(prefix="pb_oso_") as d:
        old, tempfile.tempdir = tempfile.tempdir, d
        try:
            yield
        finally:
            tempfile.tempdir = old


def update_script(node: bpy.types.Node) -> None:
    """Recompile a script node's text and refresh its sockets; raise ScriptError on failure."""
    setup()
    import cycles.osl
    messages: list[str] = []

    def report(kind, msg):
        messages.append(f"{'/'.join(sorted(kind))}: {msg}")
    with _captured_fds() as log, _own_tempdir():
        ok = cycles.osl.update_script_node(node, report)
    if not ok or not node.inputs:
        raise ScriptError(f"OSL script {node.script.name if node.script else '?'} failed to compile: "
                          + "; ".join(messages) + ("\n" + log[0] if log[0].strip() else ""))


setup()  # importing this module is enough (core.imageio's docstring relies on it)


def blend_relative_path() -> set[str]:
    """A path property's options that let it hold ``//`` (relative to the .blend): 4.5 added the
    option and 5.0 warns without it; 4.2 refuses its name."""
    return {"PATH_SUPPORTS_BLEND_RELATIVE"} if bpy.app.version >= (4, 5, 0) else set()


def light_has(prop: str) -> bool:
    """Whether this Blender's lamps have ``prop``: ``exposure``, ``use_temperature`` and
    ``temperature`` arrived in 4.5 (4.2 has none of them)."""
    return prop in bpy.types.Light.bl_rna.properties


def bump_correction() -> str:
    """Which correction Cycles applies to a Lambert lobe under a shading normal in this
    Blender (``core.lamps.BUMP_CORRECTIONS``): measured ``chiang`` on 4.2, ``ggx`` on 4.5 and
    5.0 (4.3 and 4.4, untested, are taken as 4.2)."""
    return "chiang" if bpy.app.version < (4, 5, 0) else "ggx"


#: Cycles' GPU device types, in the order a render prefers them (OptiX before CUDA on NVIDIA).
GPU_TYPES = ("OPTIX", "CUDA", "HIP", "METAL", "ONEAPI")


def gpu_devices() -> dict[str, list[str]]:
    """The GPU devices this Blender's Cycles finds, by type (empty: none). Cycles lists the CPU
    alone for a type it has no device of."""
    import _cycles
    found = {}
    for kind in GPU_TYPES:
        names = [d[0] for d in _cycles.available_devices(kind) if d[1] == kind]
        if names:
            found[kind] = names
    return found


def use_gpu(scene) -> str:
    """Render ``scene`` in Cycles on every device of the first GPU type found; returns what, in
    words. ``ValueError`` (one line) where Blender finds none."""
    found = gpu_devices()
    if not found:
        raise ValueError("Blender finds no GPU here (" + ", ".join(GPU_TYPES) + ")")
    kind = next(iter(found))
    prefs = bpy.context.preferences.addons["cycles"].preferences
    prefs.compute_device_type = kind
    prefs.get_devices()  # fills the device list for the type
    for d in prefs.devices:
        d.use = d.type == kind
    scene.cycles.device = "GPU"
    return f"GPU ({kind}: {', '.join(found[kind])})"


def single_layer_image(image_settings) -> None:
    """Image settings that write one image, not a multilayer file: Blender 5.0 moved the
    choice from ``file_format`` (``OPEN_EXR_MULTILAYER``) to ``media_type``."""
    if hasattr(image_settings, "media_type"):
        image_settings.media_type = "IMAGE"
    elif image_settings.file_format == "OPEN_EXR_MULTILAYER":
        image_settings.file_format = "OPEN_EXR"


def leave_after_gltf_export(code: int = 0) -> None:
    """End the process now where a glTF export would crash its exit: pip bpy 4.2 segfaults at
    interpreter teardown after ``export_scene.gltf`` (measured: exit status 139 after exporting
    one plane, the file written whole; 4.5 and 5.0 exit cleanly). Output is flushed first."""
    if bpy.app.version < (4, 5, 0):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
