"""Image files through Blender's own image datablocks, for where OpenImageIO is missing.

Blender 4.2 bundles no OpenImageIO Python module, so inside that application ``core.imageio``
would have no image library. ``runtime.setup()`` hands it ``BACKEND`` instead. What it can and
cannot do, measured with the pip modules:

* reads every format Blender loads, as raw data (the datablock is set to Non-Color with
  channel-packed alpha before its pixels are touched, so no colour transform or
  premultiplication applies); Blender holds every image as RGBA, and its bit depth says how
  many channels the file had (8, 24 or 32 bits a pixel for byte images; 4x that for float);
* writes float EXR only (Blender's ``Image.save`` picks neither bit depth nor channel count):
  a one-channel map is stored as R = G = B, a two-channel one in R and G (B = 0), so channel
  ``i`` of the map is channel ``i`` of the file either way;
* stores no metadata in the file (Blender writes no custom header fields): the bake's
  metadata (layout, source) lives on the image datablock the add-on loads the map into.

The temporary datablocks are removed whatever happens.
"""
from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np

from ..core import imageio


def _channels(image: bpy.types.Image) -> int:
    """How many channels the file had: Blender's depth is bits a pixel (x4 for float buffers)."""
    planes = image.depth // 4 if image.is_float else image.depth
    return {8: 1, 16: 2, 24: 3, 32: 4}.get(planes, 4)


class _BlenderImages:
    name = "Blender's image datablocks"
    formats = ("exr",)

    def read(self, path: Path) -> tuple[np.ndarray, imageio.ImageInfo]:
        try:
            image = bpy.data.images.load(str(path), check_existing=False)
        except RuntimeError as e:
            raise imageio.ImageError(f"{path}: cannot be read as an image ({str(e).strip()})") from None
        try:
            image.colorspace_settings.name = "Non-Color"
            image.alpha_mode = "CHANNEL_PACKED"
            w, h = image.size
            if w <= 0 or h <= 0 or not image.has_data and not ensure_loaded(image):
                raise imageio.ImageError(f"{path}: cannot be read as an image (no pixels)")
            w, h = image.size
            n = min(_channels(image), image.channels)
            px = np.ascontiguousarray(pixels(image)[..., :n])
            info = imageio.ImageInfo(Path(path), w, h, n, "float" if image.is_float else "uint8",
                                     3 if n == 4 else -1, imageio.channel_names(n), {})
            return px, info
        finally:
            bpy.data.images.remove(image)

    def write(self, path: Path, pixels: np.ndarray, fmt: str, meta: dict) -> None:
        h, w, n = pixels.shape
        rgba = np.zeros((h, w, 4), np.float32)
        rgba[..., 3] = 1.0
        if n == 1:
            rgba[..., :3] = pixels
        else:
            rgba[..., :min(n, 4)] = pixels[..., :4]
        image = bpy.data.images.new(f".pb_write_{path.name}", w, h, alpha=n == 4, float_buffer=True, is_data=True)
        try:
            image.pixels.foreach_set(np.ascontiguousarray(rgba[::-1]).ravel())
            image.filepath_raw = str(path)
            image.file_format = "OPEN_EXR"
            try:
                image.save()
            except RuntimeError as e:
                raise imageio.ImageError(str(e).strip() or "Blender could not save it") from None
        finally:
            bpy.data.images.remove(image)


def pixels(image: bpy.types.Image) -> np.ndarray:
    """A loaded image's pixels as float32 (rows, cols, channels), row 0 at the *top* (file order)."""
    w, h = image.size
    px = np.empty(w * h * image.channels, np.float32)
    image.pixels.foreach_get(px)
    return np.ascontiguousarray(px.reshape(h, w, image.channels)[::-1])


def ensure_loaded(image: bpy.types.Image) -> bool:
    """Load a file-backed image's pixels if they are not in memory; False when there are none."""
    try:
        image.pixels[0]  # forces a load of file-backed images
    except (IndexError, RuntimeError):
        return False
    return image.has_data and image.size[0] > 0


BACKEND = _BlenderImages()
