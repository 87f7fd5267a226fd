"""The command line's one rule for bad inputs and endings, and the checks every job makes first.

Every subcommand ends with one of these exit statuses (the README states them):

- 0: done;
- 1: the job ran and something failed (a render, an input of several); each failure is named;
- 2: refused before any work (an option, a missing or unreadable input, an output that cannot be
  written): one line ``perturbed-brdf COMMAND: ...`` on stderr and nothing written;
- 130: interrupted (Ctrl-C); 143: cancelled (SIGTERM, as a farm or ``systemd`` stops a job).

bpy-free: the checks read a file's first bytes, so a text file named ``.png`` or ``.blend`` is
refused in milliseconds, before Blender starts.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path

OK, FAILED, REFUSED, INTERRUPTED, CANCELLED = 0, 1, 2, 130, 143

SCENE_SUFFIXES = (".blend", ".glb", ".gltf")
IMAGE_SUFFIXES = (".png", ".exr", ".tif", ".tiff", ".jpg", ".jpeg", ".tga", ".bmp", ".hdr")

#: A .blend's first bytes: plain, gzip-compressed (before 3.0) or zstd-compressed (3.0 on).
_BLEND_MAGIC = (b"BLENDER", b"\x1f\x8b", b"\x28\xb5\x2f\xfd")
#: The name of ``writable_folder``'s probe folder (a killed process can leave one: ``batch``
#: removes an empty one from its output folder, ``batch_tasks.clean_all``).
PROBE_PREFIX = ".perturbed-brdf-probe-"


class Refused(Exception):
    """The command will not run with this input: its one-line reason (exit 2, nothing written)."""


class Failed(Exception):
    """The job ran and failed part-way (a render, Blender's tool): its one-line reason (exit 1)."""


class Cancelled(KeyboardInterrupt):
    """SIGTERM: stopped as Ctrl-C stops a job (the same clean-up runs), then exit 143."""


def existing_file(path: str | Path, what: str = "file") -> Path:
    """``path`` as a Path when it is a file; ``Refused`` when it is missing or a folder."""
    p = Path(path)
    if p.is_dir():
        raise Refused(f"{p}: is a folder; give a {what}")
    if not p.is_file():
        raise Refused(f"{p}: not found")
    return p


def scene_file(path: str | Path) -> Path:
    """A scene file (.blend, .glb, .gltf) whose first bytes are what its extension says."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in SCENE_SUFFIXES:
        raise Refused(f"{p}: not a scene file ({', '.join(SCENE_SUFFIXES)})")
    existing_file(p, "scene file")
    try:
        with open(p, "rb") as f:
            head = f.read(64)
    except OSError as e:
        raise Refused(f"{p}: cannot be read ({e.strerror or e})") from None
    ok = {".blend": head.startswith(_BLEND_MAGIC), ".glb": head.startswith(b"glTF"),
          ".gltf": head.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(b"{")}[suffix]
    if not ok:
        kind = {".blend": "a .blend", ".glb": "a binary glTF", ".gltf": "a glTF (JSON)"}[suffix]
        raise Refused(f"{p}: not {kind} file (its first bytes say otherwise)")
    if suffix == ".gltf":
        _gltf_json(p)
    return p


def _gltf_json(p: Path) -> None:
    try:
        json.loads(p.read_text(encoding="utf-8-sig"))
    except (ValueError, UnicodeDecodeError) as e:
        raise Refused(f"{p}: not a glTF (JSON) file ({e})") from None


def image_file(path: str | Path) -> Path:
    """An image file that OpenImageIO opens (its header only: milliseconds)."""
    from ..core.imageio import ImageError, Reader, native_stderr_silenced
    p = existing_file(path, "image file")
    try:
        with native_stderr_silenced(), Reader(p):
            pass
    except ImageError as e:
        raise Refused(str(e)) from None
    return p


def positive(name: str, value: float) -> float:
    """A finite number above 0 (NaN, inf and negatives refused)."""
    if not (value == value and 0 < value < float("inf")):
        raise Refused(f"{name} must be a positive number, not {value}")
    return value


def writable_folder(path: str | Path, named: Path | None = None) -> Path:
    """``path`` as a folder this process can create or write into, checked by making (and
    removing) a probe folder in its nearest existing ancestor, so that nothing stays behind.
    Root passes every permission test, but not ``/proc``'s; the probe catches both. ``named``:
    the output file the message names instead of the folder."""
    p = Path(path)
    who = named or p
    if p.exists() and not p.is_dir():
        raise Refused(f"{who}: " + (f"{p} " if named else "") + "exists and is not a folder")
    anc = p.absolute()
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise Refused(f"{who}: {anc} is a file, not a folder")
    try:
        probe = tempfile.mkdtemp(prefix=PROBE_PREFIX, dir=anc)
    except OSError as e:
        raise Refused(f"{who}: cannot be written ({e.strerror or e})") from None
    # it was written; gone already, a batch's clean-up took it (batch_tasks.clean_all), and any
    # other failure to remove it is no reason to refuse
    with contextlib.suppress(OSError):
        os.rmdir(probe)
    return p


def writable_file(path: str | Path) -> Path:
    """An output file's path whose folder can be written (see ``writable_folder``)."""
    p = Path(path)
    if p.is_dir():
        raise Refused(f"{p}: is a folder; give a file name")
    writable_folder(p.parent, named=p)
    return p


@contextlib.contextmanager
def new_folder(path: Path):
    """Run a job that creates ``path``: when it is refused part-way (its scene cannot be compared,
    found only once Blender reads it), the folder goes again if this run made it, so that a
    refusal leaves nothing behind."""
    existed = path.exists()
    try:
        yield path
    except Refused:
        if not existed and path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        raise
