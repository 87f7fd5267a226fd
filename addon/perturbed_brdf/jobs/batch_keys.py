"""What a batch task's output depends on, and the key that says whether it must be done again.

bpy-free and Dask-free. A task's output depends on its input's bytes, the files the input reads
(a .gltf's buffers and images; a .blend's linked libraries and external images, listed by
Blender Asset Tracer without starting Blender), and the batch's settings (options, code,
versions). The key is the SHA-256 of all of it. Reading every byte is the worker's job (the task
returns the key it read); the client compares each file's size and modification time with the
record's, so that a library that did not change is skipped without reading a byte of it.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path

#: (path, size, mtime_ns) of one file a task read; size and mtime None when it was missing.
Stat = list


def gltf_resources(path: Path) -> list[Path]:
    """The files a .gltf reads beside it (buffers, images)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    uris = [x.get("uri") for key in ("buffers", "images") for x in doc.get(key, []) if isinstance(x, dict)]
    return [path.parent / u for u in uris if isinstance(u, str) and not u.startswith("data:")]


def blend_dependencies(path: Path) -> list[Path]:
    """A .blend's linked libraries and external files (images, sounds, caches), and theirs in turn:
    what Blender reads besides the file (packed files are inside it). A file Blender Asset Tracer
    cannot read adds nothing: its task fails on it, and its key is its own bytes."""
    from blender_asset_tracer import trace
    logging.getLogger("blender_asset_tracer").setLevel(logging.CRITICAL)  # a missing file is our answer, not its warning
    found, todo, seen = [], [Path(path)], set()
    while todo:
        blend = todo.pop()
        if str(blend) in seen:
            continue
        seen.add(str(blend))
        try:
            usages = list(trace.deps(blend))
        except Exception:  # noqa: BLE001 - BAT's errors for a truncated or foreign file have no common base
            continue
        for usage in usages:
            for f in usage.files():
                f = Path(os.path.abspath(f))
                if f.suffix.lower() == ".blend":
                    todo.append(f)
                found.append(f)
    return found


def dependencies(src: Path) -> list[Path]:
    """The input and every file its task reads, the input first, each once."""
    extra = {".gltf": gltf_resources, ".blend": blend_dependencies}.get(src.suffix.lower())
    files = [src] + (extra(src) if extra else [])
    return list(dict.fromkeys(files))


def stat(files: list) -> list[Stat]:
    """Each file's (path, size, mtime_ns); a missing file's size and mtime are None."""
    out = []
    for f in files:
        try:
            s = os.stat(f)
            out.append([str(f), s.st_size, s.st_mtime_ns])
        except OSError:
            out.append([str(f), None, None])
    return out


def unchanged(stats: list[Stat]) -> bool:
    """Whether every recorded file has the size and modification time it had (missing ones still missing)."""
    return stat([s[0] for s in stats]) == [list(s) for s in stats]


def content_key(files: list[Path], settings: str) -> str | None:
    """The SHA-256 of the settings and of each file's name and bytes; None when the input (the
    first file) cannot be read (its task says why). A missing dependency counts as missing: when
    it appears, the key changes."""
    h = hashlib.sha256(settings.encode())
    for i, f in enumerate(files):
        h.update(f.name.encode() + b"\0")
        try:
            with open(f, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    h.update(block)
        except OSError:
            if i == 0:
                return None
            h.update(b"\0missing\0")
    return h.hexdigest()


def settings_key(kind: str, job_args: list[str], versions: dict) -> str:
    """What every task's output depends on besides its input: the kind, the job's options, the
    code (every source of this package) and the versions (Blender's for convert and compare)."""
    package = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for p in sorted(package.rglob("*.py")):
        h.update(str(p.relative_to(package)).encode() + b"\0" + p.read_bytes())
    return json.dumps({"kind": kind, "args": job_args, "code": h.hexdigest(), "versions": versions}, sort_keys=True)


def digest(settings: str) -> str:
    """A short name of the settings for the record (the key holds them whole)."""
    return hashlib.sha256(settings.encode()).hexdigest()[:32]
