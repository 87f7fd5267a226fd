"""Image I/O through OpenImageIO: band-wise reading and writing, metadata, atomic output.

Inside a bpy process, import ``perturbed_brdf.blender.runtime`` first: it puts bpy's own
OpenImageIO module first on ``sys.path`` (two OpenImageIO modules in one process break
Cycles' oslquery). Everything here only does ``import OpenImageIO``.

Where OpenImageIO cannot be imported (inside Blender 4.2, which bundles none), a *fallback*
set with ``set_fallback`` does whole-image reads and writes instead (the bpy layer gives
Blender's own image datablocks); ``Reader`` and ``AtomicWriter`` keep their interface and
their promise that no partial file is left.

Alpha is always read and written *unassociated*: map channels are data, and OpenImageIO would
otherwise divide RGB by alpha when reading a PNG with an alpha channel.
"""
from __future__ import annotations

import json
import os
import contextlib
import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from .io_atomic import temp_beside

META_ATTRIBUTE = "ImageDescription"  # kept by EXR, PNG and TIFF alike
META_PREFIX = "perturbed_brdf "
#: The colour space every map records (in its metadata: EXR keeps no OpenImageIO colour-space
#: attribute, and readers guess one); maps are data, to be read as Blender's Non-Color.
DATA_COLORSPACE = "Non-Color"

#: --format name -> (file extension, OpenImageIO pixel type)
FORMATS: dict[str, tuple[str, str]] = {
    "exr": (".exr", "float"),
    "exr-half": (".exr", "half"),
    "png16": (".png", "uint16"),
    "tiff16": (".tif", "uint16"),
    "png8": (".png", "uint8"),
}
_DEFAULT_BY_EXTENSION = {".exr": "exr", ".png": "png16", ".tif": "tiff16", ".tiff": "tiff16"}


def alpha_holds_data(fmt: str, nchannels: int) -> bool:
    """Whether ``nchannels`` of data in ``fmt`` put one in an *alpha* channel that ordinary
    readers premultiply (OpenImageIO's default, most viewers and engines). PNG has no other way
    to store 2 or 4 channels; TIFF stores the fourth as a plain extra channel and EXR readers do
    not premultiply, so only PNG is affected."""
    return FORMATS[fmt][0] == ".png" and nchannels in (2, 4)


def channel_names(n: int) -> list[str]:
    """Channel names for ``n`` data channels: Y for one, then R G B A, else c0, c1, ..."""
    if n == 1:
        return ["Y"]
    return ["R", "G", "B", "A"][:n] if n <= 4 else [f"c{i}" for i in range(n)]


class ImageError(Exception):
    """A one-line, user-facing problem with a file (the message names the file)."""


def _oiio():
    import OpenImageIO  # noqa: PLC0415 - imported late so bpy's module can be chosen first
    return OpenImageIO


class Fallback(Protocol):
    """Whole-image I/O for when OpenImageIO is missing (see ``blender.image_io``)."""
    name: str
    formats: tuple[str, ...]  # the --format names it can write

    def read(self, path: Path) -> tuple[np.ndarray, "ImageInfo"]:
        """The whole image as float32 (rows, cols, channels), row 0 at the top; raise ImageError."""

    def write(self, path: Path, pixels: np.ndarray, fmt: str, meta: dict) -> None:
        """Write ``pixels`` (rows, cols, channels) to ``path`` in ``fmt``; raise ImageError(reason)."""


_fallback: Fallback | None = None


@functools.lru_cache(maxsize=1)
def has_openimageio() -> bool:
    """Whether ``import OpenImageIO`` works in this process (asked once)."""
    try:
        _oiio()
    except ImportError:
        return False
    return True


def set_fallback(backend: Fallback | None) -> None:
    """The I/O to use when OpenImageIO is missing (None: raise instead)."""
    global _fallback
    _fallback = backend


def _use_fallback() -> Fallback | None:
    if has_openimageio():
        return None
    if _fallback is None:
        raise ImageError("OpenImageIO is not installed, and no other image library was given")
    return _fallback


def format_for(path: Path, name: str | None) -> str:
    """The format name for an output path: explicit, or from the extension."""
    ext = path.suffix.lower()
    if name is None:
        if not ext:
            raise ImageError(f"{path}: cannot tell the format: the name has no extension; "
                             f"end it in .exr, .png or .tif")
        if ext not in _DEFAULT_BY_EXTENSION:
            raise ImageError(f"{path}: cannot tell the format from the extension {ext}; "
                             f"name it .exr, .png or .tif (then --format picks the storage)")
        return _DEFAULT_BY_EXTENSION[ext]
    if name not in FORMATS:
        raise ImageError(f"unknown format {name!r}; choose one of {', '.join(FORMATS)}")
    want = FORMATS[name][0]
    if ext not in ((want,) if want != ".tif" else (".tif", ".tiff")):
        raise ImageError(f"{path}: format {name} writes {want} files, not {ext or '(no extension)'}")
    return name


@dataclass
class ImageInfo:
    path: Path
    width: int
    height: int
    nchannels: int
    pixel_type: str
    alpha_channel: int
    channel_names: list[str]
    meta: dict = field(default_factory=dict)
    origin: tuple[int, int] = (0, 0)  # the data window's top-left corner in the file (EXR)
    tile: tuple[int, int] = (0, 0)  # tile width and height; (0, 0) for scanline files


def _config():
    oiio = _oiio()
    cfg = oiio.ImageSpec()
    cfg.attribute("oiio:UnassociatedAlpha", 1)
    return cfg


def _parse_meta(desc) -> dict:
    if isinstance(desc, str) and desc.startswith(META_PREFIX):
        try:
            return json.loads(desc[len(META_PREFIX):])
        except json.JSONDecodeError:
            return {}
    return {}


def _first_error(source) -> str:
    """The first line of a pending OpenImageIO error (which also clears it: a pending error
    left on a destroyed ImageInput is printed to stderr by the library)."""
    lines = source.geterror().strip().splitlines()
    return lines[0] if lines else ""


@contextlib.contextmanager
def native_stderr_silenced():
    """Silence what C libraries print to the process's stderr (libpng, OpenEXR) in this block.

    OpenImageIO also returns those messages through ``geterror``, which is where our one-line
    errors take them from, so nothing is lost but the duplicate noise."""
    import sys
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


class Reader:
    """An open image, read in bands of rows as float32 (integer types scaled to [0, 1]).

    Scanline and tiled files alike (tiled ones in whole rows of tiles, the last such block
    kept for the next band); the data window is the image (row 0 is its top row, wherever
    it sits in the file), and ``info.origin`` says where it was.
    """

    def __init__(self, path: os.PathLike | str):
        path = Path(path)
        if not path.exists():
            raise ImageError(f"{path}: no such file")
        if path.is_dir():
            raise ImageError(f"{path}: is a directory, not an image")
        if not os.access(path, os.R_OK):
            raise ImageError(f"{path}: not readable (permission denied)")
        self._inp = self._px = None
        fallback = _use_fallback()
        if fallback is not None:
            self._px, self.info = fallback.read(path)
            return
        oiio = _oiio()
        inp = oiio.ImageInput.open(str(path), _config())
        if inp is None:
            raise ImageError(f"{path}: cannot be read as an image ({_first_error(oiio) or 'unknown format'})")
        s = inp.spec()
        if s.width <= 0 or s.height <= 0 or s.depth > 1:
            inp.close()
            raise ImageError(f"{path}: image has no pixels ({s.width}x{s.height})" if s.depth <= 1
                             else f"{path}: volume images ({s.depth} deep) are not maps")
        self._inp = inp
        self._block = None  # (y0, y1, ch0, ch1, pixels): the last rows of tiles read
        self.info = ImageInfo(path, s.width, s.height, s.nchannels, str(s.format),
                              s.alpha_channel, list(s.channelnames),
                              _parse_meta(s.getattribute(META_ATTRIBUTE)),
                              (s.x, s.y), (s.tile_width, s.tile_height) if s.tile_width > 0 else (0, 0))

    def rows(self, y0: int, y1: int, ch0: int = 0, ch1: int | None = None) -> np.ndarray:
        """Rows [y0, y1) (top = 0) as a float32 array (rows, width, channels)."""
        ch1 = self.info.nchannels if ch1 is None else ch1
        if self._px is not None:
            return np.ascontiguousarray(self._px[y0:y1, :, ch0:ch1], dtype=np.float32)
        if self.info.tile[1]:
            return self._tiled_rows(y0, y1, ch0, ch1)
        oy = self.info.origin[1]
        a = self._inp.read_scanlines(0, 0, oy + y0, oy + y1, 0, ch0, ch1, "float")
        return self._checked(a, y0, y1, y1 - y0, ch1 - ch0)

    def _tiled_rows(self, y0: int, y1: int, ch0: int, ch1: int) -> np.ndarray:
        th = self.info.tile[1]
        b = self._block
        if b is None or not (b[0] <= y0 and y1 <= b[1] and b[2:4] == (ch0, ch1)):
            t0, t1 = y0 // th * th, min(self.info.height, -(-y1 // th) * th)
            (ox, oy), w = self.info.origin, self.info.width
            a = self._inp.read_tiles(0, 0, ox, ox + w, oy + t0, oy + t1, 0, 1, ch0, ch1, "float")
            b = self._block = (t0, t1, ch0, ch1, self._checked(a, t0, t1, t1 - t0, ch1 - ch0))
        return b[4][y0 - b[0]:y1 - b[0]]

    def _checked(self, a, y0: int, y1: int, rows: int, channels: int) -> np.ndarray:
        # a truncated TIFF read across its missing strips returns pixels (zeros there) and leaves
        # the error pending: the pixels are not the file's
        pending = _first_error(self._inp) if self._inp.has_error else ""
        if a is None or not isinstance(a, np.ndarray) or pending:
            raise ImageError(f"{self.info.path}: read failed at rows {y0}-{y1} "
                             f"({pending or _first_error(self._inp) or 'truncated or corrupt file'})")
        return np.asarray(a, dtype=np.float32).reshape(rows, self.info.width, channels)

    def close(self) -> None:
        self._px = self._block = None
        if self._inp is not None:
            self._inp.close()
            _first_error(self._inp)  # a close error is not the caller's problem; don't let it print
            self._inp = None

    def __enter__(self) -> "Reader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class AtomicWriter:
    """Writes an image in bands to a temporary file beside the target; ``commit`` renames it.

    Until ``commit`` the target is untouched; ``abort`` (or an exception in a ``with``
    block) removes the temporary file, so no partial output is ever left.
    """

    def __init__(self, path: os.PathLike | str, width: int, height: int, channels: list[str],
                 fmt: str, meta: dict):
        self.path = Path(path)
        ext, pixel_type = FORMATS[fmt]
        self._next = 0
        self.height = height
        self._fallback = _use_fallback()
        if self._fallback is not None:  # collect the rows; write the whole image at commit
            if fmt not in self._fallback.formats:
                raise ImageError(f"{self.path}: format {fmt} needs OpenImageIO, which this process lacks "
                                 f"({self._fallback.name} write {', '.join(self._fallback.formats)})")
            self._fmt, self._meta = fmt, meta
            self._buf = np.zeros((height, width, len(channels)), np.float32)
            self._tmp = self._temp(ext)
            self._out = self._buf
            return
        oiio = _oiio()
        self._tmp = self._temp(ext)
        spec = oiio.ImageSpec(width, height, len(channels), pixel_type)
        spec.channelnames = tuple(channels)
        spec.attribute(META_ATTRIBUTE, META_PREFIX + json.dumps(meta, sort_keys=True))
        spec.attribute("oiio:UnassociatedAlpha", 1)
        spec.attribute("oiio:ColorSpace", "Raw")  # data, not colour
        spec.attribute("DateTime", "")  # none (EXR and TIFF would stamp the hour): the same bake, the same bytes
        if ext == ".tif":
            spec.alpha_channel = -1  # a fourth channel is data (an "unspecified" extra sample), not alpha
        if ext == ".exr":
            spec.attribute("compression", "zip")
        out = oiio.ImageOutput.create(str(self._tmp))
        if out is None or not out.open(str(self._tmp), spec):
            err = (out.geterror() if out is not None else oiio.geterror()).strip()
            self._tmp.unlink(missing_ok=True)
            raise ImageError(f"{self.path}: cannot be written ({err or 'unknown error'})")
        self._out = out

    def _temp(self, ext: str) -> Path:
        try:
            return temp_beside(self.path, self.path.suffix or ext)
        except OSError as e:  # the output's folder refuses new files: name the output, not the input
            raise ImageError(f"{self.path}: cannot be written ({e.strerror or e})") from None

    def write_rows(self, rows: np.ndarray) -> None:
        y0 = self._next
        y1 = y0 + rows.shape[0]
        if self._fallback is not None:
            self._buf[y0:y1] = rows.reshape(y1 - y0, *self._buf.shape[1:])
        elif not self._out.write_scanlines(y0, y1, 0, np.ascontiguousarray(rows, dtype=np.float32)):
            raise ImageError(f"{self.path}: write failed ({self._out.geterror().strip()})")
        self._next = y1

    def commit(self) -> None:
        if self._next != self.height:
            raise ImageError(f"{self.path}: internal error: {self._next} of {self.height} rows written")
        if self._fallback is not None:
            try:
                self._fallback.write(self._tmp, self._buf, self._fmt, self._meta)
            except ImageError as e:
                self.abort()
                raise ImageError(f"{self.path}: cannot be written ({e})") from None
            except BaseException:
                self.abort()
                raise
            self._out = None
            os.replace(self._tmp, self.path)
            return
        ok = self._out.close()
        self._out = None
        if ok is False:
            self.abort()
            raise ImageError(f"{self.path}: closing failed")
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        if self._out is not None and self._fallback is None:
            self._out.close()
        self._out = None
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> "AtomicWriter":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is not None or self._out is not None:
            self.abort()


def read_image(path: os.PathLike | str) -> tuple[np.ndarray, ImageInfo]:
    """The whole image as float32 (height, width, channels) and its info."""
    with Reader(path) as r:
        return r.rows(0, r.info.height), r.info


def write_image(path: os.PathLike | str, pixels: np.ndarray, fmt: str | None = None,
                meta: dict | None = None, channels: list[str] | None = None) -> None:
    """Write a whole (height, width, channels) array atomically."""
    path = Path(path)
    px = pixels if pixels.ndim == 3 else pixels[..., None]
    with AtomicWriter(path, px.shape[1], px.shape[0], channels or channel_names(px.shape[2]),
                      format_for(path, fmt), meta or {}) as w:
        w.write_rows(px)
        w.commit()
