"""Baking: height or normal maps to cosine-offset maps, in bands of rows (bounded memory).

Conventions
-----------
* Tangent space is OpenGL's: +x = +U (right), +y = +V (up in the image, i.e. towards row 0),
  +z out of the surface. DirectX maps have y flipped; ``convention="directx"`` undoes it.
* ``strength`` is the height difference, in texel widths, of a full-range step: going from
  height 0 to height 1 rises ``strength`` texels. Heights are the file's values scaled to
  [0, 1] for integer types and taken as they are for float types.
* Map layouts (channels in order, R G B A). Signed values (the tilt direction) are stored as
  ``(v + 1) / 2`` in every format, like a normal map, so one decode works for all formats:

  ========== ============================== ==========================================
  layout     channels                       for
  ========== ============================== ==========================================
  cos        cos dg                         the paper's one-channel map (isotropic)
  cos_sin    cos dg, sin dg                 isotropic with sin dg stored, not approximated
  cos_tilt   cos dg, dx, dy (unit tilt)     the signed method (sin dg approximated)
  cos_sin_tilt  cos dg, sin dg, dx, dy      signed or exact with nothing approximated
  ========== ============================== ==========================================

The file's metadata (``ImageDescription``, JSON after ``perturbed_brdf ``) records layout,
source, strength, filter, edges, convention and encoding, and how unlike neighbouring texels are
(``neighbours``, ``core.spread``: measured in a first pass over the source, since the header is
written first); ``load_offset_map`` reads it back.
"""
from __future__ import annotations

import contextlib
import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import brdf, spread
from .imageio import (DATA_COLORSPACE, AtomicWriter, FORMATS, ImageError, Reader, alpha_holds_data,
                      channel_names, format_for)

#: The offset map layouts: the parts each stores, channel by channel. ``dx, dy`` is the unit
#: tilt direction d; ``sdx, sdy`` is sin dg * d (the normal's own x and y); ``z`` is cos dg stored
#: signed, as the normal's z: the ``normal`` layout is the tangent-space normal map itself, so an
#: artist's map serves as its own offset map, read (and filtered) as classic reads it. The order
#: is the shader's ``Layout`` selector (``core.contract``); append, never reorder.
LAYOUTS: dict[str, tuple[str, ...]] = {
    "cos": ("cos",),
    "cos_sin": ("cos", "sin"),
    "cos_tilt": ("cos", "dx", "dy"),
    "cos_sin_tilt": ("cos", "sin", "dx", "dy"),
    "cos_dxdy": ("cos", "sdx", "sdy"),
    "normal": ("sdx", "sdy", "z"),
}
#: The layout that is a tangent-space normal map (OpenGL, (v + 1) / 2): the classic method's image.
NORMAL_LAYOUT = "normal"
#: One line per layout, for the panel and the command line.
LAYOUT_SUMMARY = {
    "cos": "cos dg only: the paper's one-channel map (isotropic)",
    "cos_sin": "cos dg and sin dg",
    "cos_tilt": "cos dg and the unit tilt direction (signed, exact)",
    "cos_sin_tilt": "cos dg, sin dg and the unit tilt: nothing approximated",
    "cos_dxdy": "cos dg and sin dg times the tilt: exact with no sine, no normalization",
    "normal": "the normal map itself (x, y, z): read and filtered as classic reads it",
}
#: The layout a bake writes unless told otherwise: in ``./run report`` (three scenes, two exponents)
#: it had fewer 8-bit pixels off classic than cos_sin_tilt in all six blocks, needs one channel less, and in EEVEE,
#: renormalized, equals classic (its filtered offset is the filtered normal).
DEFAULT_LAYOUT = "cos_dxdy"
#: A height bake's strength unless told otherwise: a full-range step (0 to 1) rises four texel
#: widths, so a hard edge's central-difference slope is 2 (63 degrees): clear relief that stays off
#: grazing. The panel, ``bake``, ``compare --height`` and ``convert`` all use it.
DEFAULT_STRENGTH = 4.0
#: Parts stored signed, as (v + 1) / 2.
SIGNED = {"dx", "dy", "sdx", "sdy", "z"}
FILTERS = ("central", "sobel", "scharr")
EDGES = ("wrap", "clamp")
CONVENTIONS = ("opengl", "directx")
NORMAL_ENCODINGS = ("rgb", "zzero", "xy")
FORMAT_VERSION = 1
BAND_ROWS = 256
#: Largest strength accepted: beyond it the slopes of a full-range step (0.5 * strength per
#: texel) squared overflow float32 (3.4e38) and every texel would come out flat.
MAX_STRENGTH = 1e18

_SMOOTH = {"central": None, "sobel": (1.0, 2.0, 1.0), "scharr": (3.0, 10.0, 3.0)}


@dataclass
class BakeOptions:
    """Everything that decides a bake; recorded in the output's metadata."""

    source: str = "height"  # "height" or "normal"
    strength: float = DEFAULT_STRENGTH
    filter: str = "central"
    edges: str = "wrap"
    convention: str = "opengl"
    flip_x: bool = False  # a normal map written with x negated (some tools do)
    flip_y: bool = False  # green negated: the same as convention="directx" (both: no flip)
    normal_encoding: str = "rgb"
    channel: int | None = None  # height channel; None: mean of the colour channels
    layout: str = DEFAULT_LAYOUT
    format: str | None = None  # None: from the output extension
    #: a normal map's strength as Blender's Normal Map node applies it (``apply_strength``)
    normal_strength: float = 1.0

    def validate(self) -> None:
        def pick(name, value, allowed):
            if value not in allowed:
                raise ImageError(f"unknown {name} {value!r}; choose one of {', '.join(allowed)}")
        pick("source", self.source, ("height", "normal"))
        pick("filter", self.filter, FILTERS)
        pick("edges", self.edges, EDGES)
        pick("convention", self.convention, CONVENTIONS)
        pick("normal encoding", self.normal_encoding, NORMAL_ENCODINGS)
        pick("layout", self.layout, tuple(LAYOUTS))
        if not (math.isfinite(self.strength) and self.strength > 0):
            raise ImageError(f"strength must be a positive number, not {self.strength}")
        if self.source == "height" and (self.flip_x or self.flip_y):
            raise ImageError("--flip-x and --flip-y are for normal-map inputs (--from normal)")
        if not (math.isfinite(self.normal_strength) and self.normal_strength >= 0):
            raise ImageError(f"normal strength must be a number >= 0, not {self.normal_strength}")
        if self.strength > MAX_STRENGTH:
            raise ImageError(f"strength {self.strength:g} is too large: the slopes would overflow float32 "
                             f"(usable: up to {MAX_STRENGTH:g})")


@dataclass
class BakeResult:
    input: str
    output: str
    width: int
    height: int
    normal_output: str | None = None
    warnings: list[str] = field(default_factory=list)
    invalid_texels: int = 0
    #: how unlike neighbouring texels are (``core.spread``'s record), also in the map's metadata
    neighbours: dict | None = None


# ---------------------------------------------------------------------------------------
# Pure array functions


def normals_from_height(h: np.ndarray, strength: float, filter: str = "central",
                        edges: str = "wrap", halo: bool = False) -> np.ndarray:
    """Unit OpenGL tangent-space normals (rows, width, 3) from heights (rows, width).

    With ``halo=True`` the first and last rows of ``h`` are neighbours only (a band read with
    one extra row above and below) and the result has two rows fewer.
    """
    with np.errstate(over="ignore", invalid="ignore"):  # callers check the result (z > 0)
        return _normals_from_height(np.asarray(h, dtype=np.float32), strength, filter, edges, halo)


def _normals_from_height(h, strength, filter, edges, halo):
    if not halo:
        pad = "wrap" if edges == "wrap" else "edge"
        h = np.pad(h, ((1, 1), (0, 0)), mode=pad)
    wrap = edges == "wrap"
    # d/du: +u = +column; d/dv: +v = up = previous row (slices, no padded copies)
    du = np.empty_like(h)
    np.subtract(h[:, 2:], h[:, :-2], out=du[:, 1:-1])
    du[:, 0] = h[:, 1] - (h[:, -1] if wrap else h[:, 0])
    du[:, -1] = (h[:, 0] if wrap else h[:, -1]) - h[:, -2]
    du *= np.float32(0.5)
    dv = (h[:-2] - h[2:]) * np.float32(0.5)
    smooth = _SMOOTH[filter]
    if smooth is None:
        du = du[1:-1]
    else:
        a, b, c = (np.float32(v / sum(smooth)) for v in smooth)
        du = a * du[:-2] + b * du[1:-1] + c * du[2:]
        left = np.roll(dv, 1, axis=1)
        right = np.roll(dv, -1, axis=1)
        if not wrap:
            left[:, 0] = dv[:, 0]
            right[:, -1] = dv[:, -1]
        dv = a * left + b * dv + c * right
    k = np.float32(-strength)
    n = np.empty(du.shape + (3,), np.float32)
    np.multiply(du, k, out=n[..., 0])
    np.multiply(dv, k, out=n[..., 1])
    inv = n[..., 2]
    np.multiply(n[..., 0], n[..., 0], out=inv)
    inv += n[..., 1] * n[..., 1]
    inv += np.float32(1.0)
    np.sqrt(inv, out=inv)
    np.divide(np.float32(1.0), inv, out=inv)
    n[..., 0] *= inv
    n[..., 1] *= inv
    return n


def decode_normals(rgb: np.ndarray, convention: str = "opengl",
                   encoding: str = "rgb", flip_x: bool = False,
                   lengths: list | None = None, strength: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals and a mask of texels that cannot be normals (made flat) from map values.

    ``rgb``: ``x, y = 2 v - 1``; ``zzero``: blue holds z in [0, 1]; ``xy``: z is derived.
    ``flip_x`` negates x; ``convention="directx"`` negates y. ``lengths``, when given, gets
    the texels' lengths before normalization appended (for the plausibility warnings).
    ``strength``: a Normal Map node's, as Blender's applies it to the decoded vector before
    normalizing: ``x, y`` times s, ``z`` mixed towards 1 by ``1 - clamp(s, 0, 1)``.
    """
    v = np.asarray(rgb, dtype=np.float32)
    x = 2.0 * v[..., 0] - 1.0
    y = 2.0 * v[..., 1] - 1.0
    if flip_x:
        x = -x
    if convention == "directx":
        y = -y
    if encoding == "xy":
        z = np.sqrt(np.clip(1.0 - x * x - y * y, 0.0, None))
    elif encoding == "zzero":
        z = v[..., 2]
    else:
        z = 2.0 * v[..., 2] - 1.0
    # per component, not np.linalg.norm over a stacked last axis: the same float32 sums in the
    # same order, a third of the time (a bake decodes every texel twice)
    with np.errstate(all="ignore"):
        length = np.sqrt(x * x + y * y + z * z)
        if lengths is not None:
            lengths.append(length)
        bad = ~np.isfinite(length) | (length < 1e-6) | ~(z > 0)  # xy outside the disc: z = 0
        if strength != 1.0:
            s = np.float32(strength)
            x, y, z = s * x, s * y, 1.0 + np.float32(min(max(strength, 0.0), 1.0)) * (z - 1.0)
            length = np.sqrt(x * x + y * y + z * z)
            bad |= ~(length >= 1e-6)
        length = np.where(bad, np.float32(1.0), length)  # a new array: ``lengths`` keeps the old
        n = np.empty(x.shape + (3,), np.float32)
        for i, c in enumerate((x, y, z)):
            np.divide(c, length, out=n[..., i])
        n[bad] = (0.0, 0.0, 1.0)
    return n, bad


def cos_part(layout: str) -> str:
    """The part of ``layout`` that holds cos dg: ``cos``, or ``z`` (stored signed) in the normal
    layout."""
    return "cos" if "cos" in LAYOUTS[layout] else "z"


def is_offset_layout(layout) -> bool:
    """Whether a map's metadata layout makes it an offset map that no bake should take as its
    source (the normal layout is a normal map, which a bake may take)."""
    return layout in LAYOUTS and layout != NORMAL_LAYOUT


def encode_layout(n: np.ndarray, layout: str) -> np.ndarray:
    """Map channels (..., k) of unit tangent-space normals for ``layout``."""
    names = LAYOUTS[layout]
    n = np.asarray(n, dtype=np.float32)
    out = np.empty(n.shape[:-1] + (len(names),), np.float32)
    sin = np.hypot(n[..., 0], n[..., 1])
    parts = {"cos": n[..., 2], "z": n[..., 2], "sin": sin, "sdx": n[..., 0], "sdy": n[..., 1]}
    if "dx" in names:
        flat = sin <= np.finfo(np.float32).tiny
        safe = np.where(flat, np.float32(1.0), sin)
        # a flat texel has no tilt: (1, 0) by convention, as in brdf
        parts["dx"] = np.where(flat, np.float32(1.0), n[..., 0] / safe)
        parts["dy"] = np.where(flat, np.float32(0.0), n[..., 1] / safe)
    for i, name in enumerate(names):
        out[..., i] = parts[name]
        if name in SIGNED:  # signed -> (v + 1) / 2
            out[..., i] += np.float32(1.0)
            out[..., i] *= np.float32(0.5)
    return out


def decode_layout(px: np.ndarray, layout: str, dtype=np.float64) -> brdf.Texels:
    """Texels from a map's channels (the inverse of ``encode_layout``; missing parts derived).

    ``cos`` alone gives sin = sqrt(1 - cos^2) and no tilt (unit x); used by readers of maps.
    ``sdx, sdy`` give sin = |(sdx, sdy)| and keep the product itself (``Texels.scaled``).
    In float32 this is, operation for operation, what the OSL shader and the node group do.
    """
    t = np.dtype(dtype).type
    names = LAYOUTS[layout]
    ch = {c: np.asarray(px[..., i], dtype) for i, c in enumerate(names)}
    one = t(1.0)
    for c in SIGNED & set(ch):
        ch[c] = t(2) * ch[c] - one
    cos = np.clip(ch[cos_part(layout)], -one, one)
    scaled = None
    if "sdx" in ch:
        scaled = np.stack([ch["sdx"], ch["sdy"]], -1)
        sin = np.sqrt(ch["sdx"] * ch["sdx"] + ch["sdy"] * ch["sdy"])
        d = scaled / np.maximum(sin, t(1e-12))[..., None]
        d[sin <= t(1e-12)] = (one, t(0.0))
    else:
        sin = ch["sin"] if "sin" in ch else np.sqrt((one - np.abs(cos)) * (one + np.abs(cos)))
    if "dx" in ch:
        d = np.stack([ch["dx"], ch["dy"]], -1)
        length = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])
        d = d / np.maximum(length, t(1e-12))[..., None]
    elif scaled is None:
        d = np.zeros(cos.shape + (2,), dtype)
        d[..., 0] = one
    normal = np.concatenate([d * sin[..., None], cos[..., None]], -1)
    return brdf.Texels(normal, cos, sin, d, scaled)


# ---------------------------------------------------------------------------------------
# Quantization of cos near 1


def cos_step_near_one(fmt: str, layout: str | None = None) -> float:
    """Spacing of representable values of cos dg just below 1 in the format's storage (twice
    the storage's where ``layout`` stores cos signed, as (v + 1) / 2)."""
    pixel_type = FORMATS[fmt][1]
    step = {"uint8": 1 / 255, "uint16": 1 / 65535, "half": 2.0 ** -11, "float": 2.0 ** -24}[pixel_type]
    return 2.0 * step if layout is not None and cos_part(layout) in SIGNED else step


def quantization_angle_error_deg(fmt: str, layout: str | None = None) -> float:
    """Worst error of the offset angle from storing cos dg in ``fmt``: cos in (1 - q/2, 1]
    rounds to 1, so offsets up to arccos(1 - q/2) read back as zero."""
    return math.degrees(math.acos(1.0 - cos_step_near_one(fmt, layout) / 2.0))


# ---------------------------------------------------------------------------------------
# Files


def _check_paths(src: Path, dst: Path, extra: Path | None) -> None:
    for out in [dst] + ([extra] if extra else []):
        if src.exists() and out.exists() and os.path.samefile(src, out) or \
                src.resolve() == out.resolve():
            raise ImageError(f"{out}: output path is the input file; refusing to overwrite it")
        folder = out.parent
        if not folder.is_dir():
            raise ImageError(f"{out}: output folder {folder} does not exist")
        if not os.access(folder, os.W_OK | os.X_OK):
            raise ImageError(f"{out}: output folder {folder} is not writable")
        if out.is_dir():
            raise ImageError(f"{out}: is a directory")
    if extra is not None and dst.resolve() == extra.resolve():
        raise ImageError(f"{dst}: the map and the normal output are the same file")


def _prefetched(read: Callable, spans: list[tuple[int, int]]):
    """Yield ``read(*span)`` for each span, reading the next band while this one is used
    (OpenImageIO decodes outside the GIL, so I/O and numpy overlap on two cores)."""
    if len(spans) == 1:  # one band (a small map): nothing to overlap, and a thread costs more than its read
        yield read(*spans[0])
        return
    with ThreadPoolExecutor(max_workers=1) as pool:
        fut = pool.submit(read, *spans[0]) if spans else None
        for i in range(len(spans)):
            band = fut.result()
            if i + 1 < len(spans):
                fut = pool.submit(read, *spans[i + 1])
            yield band


class _HaloBands:
    """Bands of rows with one halo row above and below, read strictly in order.

    Sequential formats (PNG) restart decoding on any backward seek, so every row is read
    once: the two rows a band shares with the next are kept. The wrap halo above row 0 is
    the last row, read once up front (a full decode for PNG, a seek for EXR/TIFF).
    """

    def __init__(self, r: Reader, edges: str, ch: tuple[int, int], band_rows: int):
        self.r, self.ch, self.wrap = r, ch, edges == "wrap"
        self.next = 0
        self.tail = None
        self.first = None
        self.last = None
        if self.wrap and r.info.height > band_rows:  # read beside the first band, on the other core
            pool = ThreadPoolExecutor(max_workers=1)
            self.last = pool.submit(self._read_last)
            pool.shutdown(wait=False)

    def _read_last(self) -> np.ndarray:
        h = self.r.info.height
        with Reader(self.r.info.path) as r2:
            return r2.rows(h - 1, h, *self.ch)

    def band(self, y0: int, y1: int) -> np.ndarray:
        h = self.r.info.height
        stop = min(h, y1 + 1)
        parts = [self.tail] if self.tail is not None else []
        if stop > self.next:
            parts.append(self.r.rows(self.next, stop, *self.ch))
            self.next = stop
        raw = np.concatenate(parts) if len(parts) > 1 else parts[0]
        self.tail = raw[-2:]
        rows = [raw]
        if y0 == 0:
            self.first = raw[:1]
            # wrap: the last row, read beside the first band, or this band's own when it is the only one
            rows.insert(0, (self.last.result() if self.last is not None else raw[-1:]) if self.wrap else raw[:1])
        if y1 == h:
            rows.append(self.first if self.wrap else raw[-1:])
        return np.concatenate(rows) if len(rows) > 1 else raw


def _height_channels(info, channel: int | None) -> tuple[tuple[int, int], bool]:
    """(channel range to read, whether to average it); alpha is never height."""
    colour = [i for i in range(info.nchannels) if i != info.alpha_channel]
    if channel is not None:
        if channel == info.alpha_channel or not 0 <= channel < info.nchannels:
            alpha = f"channel {info.alpha_channel} is alpha" if info.alpha_channel >= 0 else "no alpha"
            raise ImageError(f"{info.path}: channel {channel} is not a colour channel "
                             f"(the image has channels 0 to {info.nchannels - 1}, {alpha})")
        return (channel, channel + 1), False
    colour = colour[:3]
    return (colour[0], colour[-1] + 1), len(colour) > 1


def bake_file(src: os.PathLike | str, dst: os.PathLike | str, opts: BakeOptions,
              normal_out: os.PathLike | str | None = None,
              progress: Callable[[float], None] | None = None,
              band_rows: int = BAND_ROWS, neighbours: dict | None = None) -> BakeResult:
    """Bake one map file. Raises ``ImageError`` (one line, names the file) on any problem;
    then neither output exists (nor was an existing one changed). ``neighbours``: the source's
    record as ``measure_neighbours`` gave it, which spares the bake its first pass."""
    opts.validate()
    src, dst = Path(src), Path(dst)
    nout = Path(normal_out) if normal_out else None
    fmt = format_for(dst, opts.format)
    nfmt = format_for(nout, None) if nout else None
    _check_paths(src, dst, nout)
    with Reader(src) as r:
        info = r.info
        if info.width < 2 or info.height < 2:
            raise ImageError(f"{src}: image is {info.width}x{info.height}; at least 2x2 is needed")
        colour = info.nchannels - (info.alpha_channel >= 0)
        need = 2 if opts.normal_encoding == "xy" else 3
        if opts.source == "normal" and colour < need:
            found = f"{colour} colour channel{'s' if colour != 1 else ''}" + (" and alpha" if info.alpha_channel >= 0 else "")
            raise ImageError(f"{src}: a normal map needs {need} colour channels, this image has {found}"
                             + ("; use --normal-encoding xy for x and y only" if need == 3 and colour == 2 else ""))
        meta = _metadata(opts, src, fmt, info)
        result = BakeResult(str(src), str(dst), info.width, info.height,
                            str(nout) if nout else None)
        # a first pass measures how unlike neighbouring texels are (the header comes first)
        meta["neighbours"] = result.neighbours = neighbours or _neighbours(r, src, info, opts, band_rows)
        stats = _Stats(opts, fmt)
        with AtomicWriter(dst, info.width, info.height, channel_names(len(LAYOUTS[opts.layout])),
                          fmt, meta) as w, \
                _maybe_writer(nout, info, nfmt, {**meta, "layout": NORMAL_LAYOUT, "channels": ["x", "y", "z"],
                                                  "signed_encoding": "(v+1)/2"}) as wn:
            for y0, y1, n in _normals(r, src, info, opts, band_rows, stats, result):
                enc = encode_layout(n, opts.layout)
                stats.encoded(n, enc)
                w.write_rows(enc)
                if wn is not None:
                    wn.write_rows((n + 1.0) * 0.5)
                if progress:
                    progress(y1 / info.height)
            if wn is not None:
                wn.commit()
            try:
                w.commit()
            except Exception:
                if nout is not None:
                    nout.unlink(missing_ok=True)
                raise
    result.warnings += stats.warnings(src, dst, info, result.invalid_texels)
    return result


def _neighbours(r, src: Path, info, opts: BakeOptions, band_rows: int) -> dict:
    """``core.spread``'s record of the source's normals, band by band."""
    neighbours = spread.Spread(opts.edges if opts.source == "height" else "wrap")
    for _, _, n in _normals(r, src, info, opts, band_rows):
        neighbours.add(n)
    return neighbours.record()


def measure_neighbours(src: os.PathLike | str, opts: BakeOptions, band_rows: int = BAND_ROWS) -> dict:
    """How unlike the neighbouring texels of the normals a bake of ``src`` would store are
    (``core.spread``'s record, as a bake's first pass measures it); nothing is written. Raises
    ``ImageError`` as a bake would."""
    opts.validate()
    src = Path(src)
    with Reader(src) as r:
        return _neighbours(r, src, r.info, opts, band_rows)


def _normals(r, src: Path, info, opts: BakeOptions, band_rows: int, stats=None, result=None):
    """(first row, end row, unit normals) of the source band by band: from heights (``stats``
    sees them) or decoded from a normal map (``stats`` and ``result`` count its invalid texels);
    a height with NaN or Inf, or one too steep for float32, is an ``ImageError``."""
    if opts.source == "height":
        ch, average = _height_channels(info, opts.channel)
        read = _HaloBands(r, opts.edges, ch, band_rows).band
    else:
        read = lambda y0, y1: r.rows(y0, y1, 0, min(3, info.nchannels))  # noqa: E731
    spans = [(y0, min(info.height, y0 + band_rows)) for y0 in range(0, info.height, band_rows)]
    for (y0, y1), band in zip(spans, _prefetched(read, spans)):
        if opts.source == "height":
            if stats is not None:
                stats.heights(band)
            yield y0, y1, _from_height(band.mean(axis=-1) if average else band[..., 0], src, opts, y0, y1)
            continue
        rgb = band
        if rgb.shape[-1] == 2:
            rgb = np.concatenate([rgb, np.zeros_like(rgb[..., :1])], -1)
        lengths: list = []
        n, bad = decode_normals(rgb, _convention(opts), opts.normal_encoding, opts.flip_x, lengths,
                                opts.normal_strength)
        if result is not None:
            result.invalid_texels += int(bad.sum())
        if stats is not None:
            stats.normals(rgb, lengths[0], bad)
        yield y0, y1, n


def _from_height(h: np.ndarray, src: Path, opts: BakeOptions, y0: int, y1: int) -> np.ndarray:
    """One band's normals from its heights (with the halo rows ``_HaloBands`` adds)."""
    if not np.all(np.isfinite(h)):
        bad = int(np.count_nonzero(~np.isfinite(h)))
        raise ImageError(f"{src}: height has NaN or Inf ({bad} texel{'s' if bad != 1 else ''} "
                         f"in rows {y0}-{y1 - 1})")
    n = normals_from_height(h, opts.strength, opts.filter, opts.edges, halo=True)
    if not np.all(n[..., 2] > 0):  # slopes overflowed float32 (heights far beyond [0, 1])
        raise ImageError(f"{src}: strength {opts.strength:g} is too large for these heights "
                         f"(range {float(h.min()):g} to {float(h.max()):g}): the slopes "
                         f"overflow float32; lower it")
    return n


def _convention(opts: BakeOptions) -> str:
    """The effective green convention: ``flip_y`` toggles the one named."""
    if not opts.flip_y:
        return opts.convention
    return "opengl" if opts.convention == "directx" else "directx"


#: The options that apply to each source (the metadata stores no others).
_APPLIES = {"height": ("strength", "filter", "edges", "channel"),
            "normal": ("convention", "flip_x", "flip_y", "normal_encoding", "normal_strength")}


def _metadata(opts: BakeOptions, src: Path, fmt: str, info) -> dict:
    """What the map's file records: layout, encoding, source, and the options that applied."""
    meta = {"perturbed_brdf": FORMAT_VERSION, "layout": opts.layout,
            "channels": list(LAYOUTS[opts.layout]), "signed_encoding": "(v+1)/2",
            "source": opts.source, "source_file": src.name, "convention_out": "opengl",
            "colorspace": DATA_COLORSPACE, "format": fmt}
    meta.update({k: getattr(opts, k) for k in _APPLIES[opts.source]})
    if opts.source == "height" and opts.channel is None:
        del meta["channel"]  # the mean of the colour channels
    if info.origin != (0, 0):
        meta["data_window_origin"] = list(info.origin)
    return meta


class _Stats:
    """What the bake saw, band by band, for the warnings a map-maker expects."""

    def __init__(self, opts: BakeOptions, fmt: str):
        self.opts, self.fmt = opts, fmt
        self.texels = self.tilted = self.flattened = 0
        self.far = self.z_nonpositive = self.valid = 0
        self.length_sum = 0.0
        self.blue = [np.inf, -np.inf]
        self.rgb_sum, self.rgb_n, self.unit = np.zeros(3), 0, 0

    def heights(self, band: np.ndarray) -> None:
        """A height bake's colour texels: whether they are plainly a normal map's (``looks_normal``)."""
        if band.shape[-1] != 3:
            return
        v = band.reshape(-1, 3).astype(np.float64)
        v = v[np.all(np.isfinite(v), axis=1)]
        self.rgb_sum += v.sum(axis=0)
        self.rgb_n += len(v)
        self.unit += int(np.count_nonzero(np.abs(np.linalg.norm(2.0 * v - 1.0, axis=1) - 1.0) < 0.1))

    def looks_normal(self) -> bool:
        """Three channels centred on (0.5, 0.5, 1) whose decoded vectors are nearly all unit length:
        a tangent-space normal map, whatever it was given as."""
        if not self.rgb_n:
            return False
        r, g, b = self.rgb_sum / self.rgb_n
        return abs(r - 0.5) < 0.1 and abs(g - 0.5) < 0.1 and b > 0.8 and self.unit >= 0.9 * self.rgb_n

    def normals(self, rgb: np.ndarray, length: np.ndarray, bad: np.ndarray) -> None:
        finite = np.isfinite(length)
        valid = finite & ~bad
        self.valid += int(np.count_nonzero(valid))
        self.far += int(np.count_nonzero(valid & (np.abs(length - 1.0) > 0.2)))
        self.length_sum += float(length[valid].sum())
        self.z_nonpositive += int(np.count_nonzero(bad & finite & (length > 1e-6)))
        b = rgb[..., 2][np.isfinite(rgb[..., 2])]
        if b.size:
            self.blue = [min(self.blue[0], float(b.min())), max(self.blue[1], float(b.max()))]

    def encoded(self, n: np.ndarray, enc: np.ndarray) -> None:
        self.texels += n.shape[0] * n.shape[1]
        if "sin" in LAYOUTS[self.opts.layout] or cos_part(self.opts.layout) != "cos":
            return  # sin dg is stored, or cos is the normal's z: a cos that rounds to 1 loses nothing
        tilted = np.hypot(n[..., 0], n[..., 1]) > 1e-6
        self.tilted += int(np.count_nonzero(tilted))
        self.flattened += int(np.count_nonzero(tilted & (enc[..., 0] > 1.0 - cos_step_near_one(self.fmt) / 2)))

    def warnings(self, src: Path, dst: Path, info, invalid: int) -> list[str]:
        out, opts = [], self.opts
        if opts.source == "height" and self.looks_normal():
            r, g, b = self.rgb_sum / self.rgb_n
            out.append(f"{src}: looks like a tangent-space normal map (mean colour {r:.2f} {g:.2f} {b:.2f}, "
                       f"unit normals), baked as a height map: bake it with --from normal (the panel: Map, "
                       f"Normal Map)")
        if info.meta.get("perturbed_brdf") is not None and is_offset_layout(info.meta.get("layout")):
            out.append(f"{src}: is already a perturbed_brdf offset map (layout {info.meta['layout']}); "
                       f"baking it as a {opts.source} map gives nonsense")
        if opts.source == "height" and info.pixel_type == "uint8":
            step = height_step_angle_deg(opts.strength, opts.filter)
            if step > 1.0:
                out.append(f"{src}: 8-bit heights at strength {opts.strength:g}: one height step tilts the "
                           f"normal by {step:.2f} deg (over 1 deg: visible terraces); use a 16-bit or float "
                           f"height map, or a lower strength")
        if invalid:
            out.append(f"{src}: {invalid} texel{'s are' if invalid != 1 else ' is'} not normals "
                       f"(zero length, NaN or z <= 0) and {'were' if invalid != 1 else 'was'} made flat"
                       + self._encoding_hint(invalid))
        if opts.source == "normal" and self.valid and self.far > 0.1 * self.valid:
            mean = self.length_sum / self.valid
            out.append(f"{src}: {100 * self.far / self.valid:.0f} % of texels are far from unit length "
                       f"(mean length {mean:.3g}); is this a tangent-space normal map in this encoding?")
        if self.tilted and self.flattened > 0.1 * self.tilted:
            out.append(f"{dst}: {100 * self.flattened / self.tilted:.0f} % of the tilted texels read back "
                       f"flat: {self.fmt} stores cos dg too coarsely for this map's small offsets "
                       f"(a layout with sin, or float EXR, keeps them)")
        if self.fmt == "png8":
            out.append(f"{dst}: 8-bit storage of cos dg reads offsets below "
                       f"{quantization_angle_error_deg(self.fmt):.2f} deg as flat (png16: "
                       f"{quantization_angle_error_deg('png16'):.3f} deg, half EXR: "
                       f"{quantization_angle_error_deg('exr-half'):.2f} deg, float EXR: "
                       f"{quantization_angle_error_deg('exr'):.4f} deg)")
        if alpha_holds_data(self.fmt, len(LAYOUTS[opts.layout])):
            out.append(f"{dst}: this PNG keeps {LAYOUTS[opts.layout][-1]} in alpha: read it with unassociated "
                       f"alpha (Blender: Channel Packed, as the add-on sets; OpenImageIO: "
                       f"oiio:UnassociatedAlpha=1), or choose EXR or TIFF")
        return out

    def _encoding_hint(self, invalid: int) -> str:
        opts = self.opts
        if opts.normal_encoding != "xy" and self.blue[1] - self.blue[0] < 1e-3:
            return "; blue is constant, as in a two-channel (x, y) map: try --normal-encoding xy"
        if opts.normal_encoding == "rgb" and invalid > 0.01 * self.texels and self.z_nonpositive >= 0.5 * invalid:
            return "; most have blue <= 0.5, as when blue holds z in [0, 1]: try --normal-encoding zzero"
        return ""


def height_step_angle_deg(strength: float, filter: str = "central") -> float:
    """The tilt of the smallest slope an 8-bit height map can have (one step of 1/255 in one
    neighbour of the filter) at ``strength``."""
    smooth = _SMOOTH[filter]
    weight = 1.0 if smooth is None else min(smooth) / sum(smooth)
    return math.degrees(math.atan(strength * 0.5 * weight / 255.0))


def _maybe_writer(path, info, fmt, meta):
    if path is None:
        return contextlib.nullcontext()
    return AtomicWriter(path, info.width, info.height, channel_names(3), fmt, meta)


def load_offset_map(path: os.PathLike | str) -> tuple[brdf.Texels, dict]:
    """Read a baked map back: texels and the metadata it was written with."""
    with Reader(path) as r:
        meta = r.info.meta
        if meta.get("perturbed_brdf") is None or meta.get("layout") not in LAYOUTS:
            raise ImageError(f"{path}: not a perturbed_brdf offset map (no layout in its metadata)")
        px = r.rows(0, r.info.height)
    return decode_layout(px, meta["layout"]), meta
