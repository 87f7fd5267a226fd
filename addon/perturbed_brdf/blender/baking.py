"""Bake from what Blender holds: image datablocks (packed, generated or from files) or files.

A datablock's pixels are written to a temporary float EXR and baked by ``core.bake.bake_file``,
so files and datablocks go through the same checks and the same atomic writer.
"""
from __future__ import annotations

import atexit
import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Callable

import bpy
import numpy as np

from ..core import bake, imageio
from . import image_io, runtime  # noqa: F401 - runtime: OpenImageIO (or Blender's images) for core.imageio


class BakeInputError(ValueError):
    """A user input that cannot be baked (one line, for a Blender report)."""


def image_pixels(image: bpy.types.Image) -> np.ndarray:
    """The image's pixels as float32 (rows, cols, channels), row 0 at the *top* (file order)."""
    w, h = image.size
    if w == 0 or h == 0 or not image.has_data and not image_io.ensure_loaded(image):
        raise BakeInputError(f"image {image.name!r} has no pixels (missing file or empty image)")
    return image_io.pixels(image)


def file_of(image: bpy.types.Image, tmp: Path) -> Path | None:
    """The file an unedited image datablock holds (on disk, or its packed bytes written into
    ``tmp``), so that it bakes exactly as that file: map data, whatever colour space the
    datablock is set to (Blender converts a float buffer from sRGB to linear on load, which
    changed a 16-bit height map's cos by up to 0.22). None for generated or edited images."""
    if image.source != "FILE" or image.is_dirty:
        return None
    if image.packed_file is not None:
        name = Path(bpy.path.abspath(image.filepath) or image.name).name
        if not Path(name).suffix:  # the image library needs the format's extension
            return None
        out = tmp / name  # its own name: the map's metadata records it as the source file
        out.write_bytes(image.packed_file.data)
        return out
    path = Path(bpy.path.abspath(image.filepath)) if image.filepath else None
    return path if path is not None and path.is_file() else None


#: Folders that hold the maps of an unsaved file until they are packed (``load_map`` empties them).
_UNSAVED: set[Path] = set()


def _remove_empty_unsaved() -> None:
    """At exit, the unsaved file's folders its maps were packed out of (a run left one a convert)."""
    for folder in _UNSAVED:
        try:
            folder.rmdir()  # only if empty: a map not yet packed stays where the file names it
        except OSError:
            pass


def output_folder(setting: str, pack: bool = False) -> Path:
    """The output folder, resolved against the .blend; created if missing; must be writable. In
    a file not saved yet, ``//`` with ``pack`` is a temporary folder: the maps are packed into the
    file as they load (``load_map``), as Blender keeps a generated image, and saved with it."""
    if setting.startswith("//") and not bpy.data.filepath:
        if not pack:
            raise BakeInputError("the output folder is relative to the .blend, which is not saved yet: turn "
                                 "on Pack Maps, save the file, or choose an absolute Output Folder")
        folder = Path(tempfile.mkdtemp(prefix="pb_unsaved_"))
        if not _UNSAVED:
            atexit.register(_remove_empty_unsaved)
        _UNSAVED.add(folder)
        return folder
    folder = Path(bpy.path.abspath(setting or "//"))
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BakeInputError(f"cannot create the output folder {folder}: {e.strerror}") from None
    try:  # the real test (permission bits say nothing for root or read-only mounts)
        fd, probe = tempfile.mkstemp(prefix=".pb_write_test_", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise BakeInputError(f"the output folder {folder} is not writable ({e.strerror})") from None
    return folder


def options_from_settings(settings, **changes) -> bake.BakeOptions:
    """The bake's options as the scene settings give them (``changes`` override)."""
    opts = dict(source=settings.source, strength=settings.strength, filter=settings.filter,
                edges=settings.edges, convention=settings.convention,
                flip_x=settings.flip_x and settings.source == "normal",
                layout=settings.layout, format=settings.format)
    opts.update(changes)
    return bake.BakeOptions(**opts)


def bake_from_settings(settings, progress: Callable[[float], None] | None = None) -> bake.BakeResult:
    """Bake per the scene settings; returns the result (output paths, warnings)."""
    opts = options_from_settings(settings)
    folder = output_folder(settings.output_dir, settings.pack_map)
    normal = needs_normal_output(settings)
    if settings.source_kind == "IMAGE":
        if settings.image is None:
            raise BakeInputError("choose a source image")
        return bake_image(settings.image, opts, folder, normal, progress)
    if not settings.filepath:
        raise BakeInputError("choose a source file")
    src = Path(bpy.path.abspath(settings.filepath))
    if not src.is_file():
        raise BakeInputError(f"source file {src} not found")
    dst, nout = output_paths(src.stem, opts, folder, normal)
    return bake.bake_file(src, dst, opts, normal_out=nout, progress=progress)


def output_paths(stem: str, opts: bake.BakeOptions, folder: Path, normal: bool) -> tuple[Path, Path | None]:
    """Where a bake of ``stem`` writes: the offset map, and the normal map when ``normal``."""
    ext = imageio.FORMATS[opts.format][0]
    return (folder / f"{stem}_offset_{opts.layout}{ext}",
            folder / f"{stem}_normal{ext}" if normal else None)


def bake_image(image: bpy.types.Image, opts: bake.BakeOptions, folder: Path, normal_output: bool,
               progress: Callable[[float], None] | None = None, stem: str | None = None,
               neighbours: dict | None = None) -> bake.BakeResult:
    """Bake an image datablock into ``folder`` (names from ``stem``, default the image's): from
    its file's bytes when it is an unedited file or packed image, else from its pixels. The
    messages name the image, not the temporary file it went through."""
    stem = stem or bpy.path.clean_name(Path(image.name).stem)
    dst, nout = output_paths(stem, opts, folder, normal_output)
    with _source_file(image, opts, stem) as (src, relabel):
        result = relabel(lambda: bake.bake_file(src, dst, opts, normal_out=nout, progress=progress,
                                                neighbours=neighbours))
        result.warnings = [relabel.text(w) for w in result.warnings]
        return result


def image_neighbours(image: bpy.types.Image, opts: bake.BakeOptions) -> dict:
    """How unlike the neighbouring texels of the image's normals are (``core.spread``'s record,
    as a bake of it would measure), with nothing written."""
    with _source_file(image, opts, bpy.path.clean_name(Path(image.name).stem)) as (src, relabel):
        return relabel(lambda: bake.measure_neighbours(src, opts))


class _Relabel:
    """Runs a reader of a temporary copy of an image, its errors naming the image instead."""

    def __init__(self, tmp_src: Path | None, label: str):
        self.tmp_src, self.label = tmp_src, label

    def text(self, line: str) -> str:
        return line.replace(str(self.tmp_src), self.label) if self.tmp_src else line

    def __call__(self, read):
        try:
            return read()
        except imageio.ImageError as e:
            if self.tmp_src is None:
                raise
            raise imageio.ImageError(self.text(str(e))) from None


@contextlib.contextmanager
def _source_file(image: bpy.types.Image, opts: bake.BakeOptions, stem: str):
    """(the file a bake of ``image`` reads, a ``_Relabel``): the user's own file where it is an
    unedited file, else a temporary copy of its packed bytes or its pixels."""
    with tempfile.TemporaryDirectory(prefix="pb_bake_") as tmp:
        src = file_of(image, Path(tmp))
        if src is None:  # generated, edited or otherwise without its file: its pixels
            src = Path(tmp) / f"{stem}.exr"
            px = image_pixels(image)
            if opts.source == "height":  # colour channels only: alpha is not height
                px = px[..., :3] if px.shape[-1] >= 3 else px[..., :1]
            imageio.write_image(src, px)
        own = not str(src).startswith(tmp)  # a file the user has: its own path
        yield src, _Relabel(None if own else src, f"image {image.name!r}")


def needs_normal_output(settings) -> bool:
    """Whether the bake writes a normal map for the classic method beside the offset map: from
    a height map always; from a normal map only when the source cannot serve as it is (not
    OpenGL, flipped, or an image datablock that Blender reads as colour, not data)."""
    if settings.source == "height":
        return True
    if settings.convention != "opengl" or settings.flip_x:
        return True
    return settings.source_kind == "IMAGE" and settings.image is not None and not is_data(settings.image)


def is_data(image: bpy.types.Image) -> bool:
    """Whether Blender reads the image's pixels as data (no colour transform)."""
    return image.colorspace_settings.is_data or image.colorspace_settings.name in ("Non-Color", "Raw")


def classic_source(settings) -> bpy.types.Image | None:
    """After a bake from a normal map that needed no normal output: the source itself, as the
    classic method's normal image (a file is loaded as Non-Color data)."""
    if settings.source != "normal" or needs_normal_output(settings):
        return None
    if settings.source_kind == "IMAGE":
        return settings.image
    img = bpy.data.images.load(bpy.path.abspath(settings.filepath), check_existing=True)
    img.colorspace_settings.name = "Non-Color"
    return img


def load_map(path: str | os.PathLike, pack: bool, layout: str | None = None) -> bpy.types.Image:
    """Load (or reload) a baked map as Non-Color data with channel-packed alpha.

    ``layout`` is kept on the image too, for when it is packed and the file is gone."""
    path = str(path)
    img = next((i for i in bpy.data.images if i.filepath and os.path.abspath(bpy.path.abspath(i.filepath)) == os.path.abspath(path)), None)
    if img is None:
        img = bpy.data.images.load(path)
    else:
        if img.packed_file:
            img.unpack(method="REMOVE")
        img.reload()
    img.colorspace_settings.name = "Non-Color"
    img.alpha_mode = "CHANNEL_PACKED"
    # a float map is data: the GPU (EEVEE) would otherwise hold it in half floats, whose 2^-11
    # steps shift a unit normal's length by up to 1e-3, and cos^n of it by n times that
    img.use_half_precision = False
    if layout:
        img["perturbed_brdf_layout"] = layout
    neighbours = _file_meta(path).get("neighbours")
    if neighbours:  # kept on the image too, like the layout
        img[NEIGHBOURS] = json.dumps(neighbours)
    if pack and Path(path).parent in _UNSAVED:
        # an unsaved file's map lives in the file from now on, packed under the path Unpack
        # writes it to beside the saved .blend (the packed file keeps the path it was packed from)
        data = Path(path).read_bytes()
        img.filepath_raw = "//" + Path(path).name
        img.pack(data=data, data_len=len(data))
        Path(path).unlink(missing_ok=True)  # (the empty folder stays: a convert bakes on into it)
    elif pack:
        img.pack()
    return img


def map_layout(image: bpy.types.Image) -> str | None:
    """The layout recorded in a baked map's metadata (None when unknown)."""
    if "perturbed_brdf_layout" in image:
        return image["perturbed_brdf_layout"]
    return _file_meta(bpy.path.abspath(image.filepath) if image.filepath else "").get("layout")


#: The image's property that keeps its map's neighbour spread (``core.spread``), as JSON.
NEIGHBOURS = "perturbed_brdf_neighbours"


def map_neighbours(image: bpy.types.Image | None) -> dict | None:
    """How unlike a baked map's neighbouring texels are (``core.spread``'s record, which the bake
    writes in the map's metadata); None when the map does not say (baked by an older version)."""
    if image is None:
        return None
    if NEIGHBOURS in image:
        try:
            return json.loads(image[NEIGHBOURS])
        except (TypeError, ValueError):
            return None
    return _file_meta(bpy.path.abspath(image.filepath) if image.filepath else "").get("neighbours")


def _file_meta(path: str) -> dict:
    """A baked map file's metadata ({} when there is no readable file)."""
    if not path or not os.path.isfile(path):
        return {}
    try:
        with imageio.Reader(path) as r:
            return dict(r.info.meta or {})
    except imageio.ImageError:
        return {}
