"""A content-addressed cache of expensive renders (the comparison's truth), in the user's cache
directory (``platformdirs``: ``~/.cache/perturbed-brdf`` on Linux) or ``$PERTURBED_BRDF_CACHE``.

An entry is a folder named by the SHA-256 of everything its files depend on (the caller builds
the key: ``key()``); it holds the files and ``entry.json``. A stored entry is never changed in
place: ``store`` writes a new folder beside it and renames it over, so a reader sees a whole
entry or none, and two processes storing one key leave one whole entry. bpy-free.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

#: Where the cache lives when set (the tests point it at a folder of their own).
ENV = "PERTURBED_BRDF_CACHE"
#: Set to anything but empty or 0 to bypass the cache everywhere (``compare --no-cache`` sets it
#: to 1 for its workers).
ENV_OFF = "PERTURBED_BRDF_NO_CACHE"


def root() -> Path:
    """The cache's folder (not created)."""
    if os.environ.get(ENV):
        return Path(os.environ[ENV])
    import platformdirs
    return Path(platformdirs.user_cache_dir("perturbed-brdf", appauthor=False))


def enabled() -> bool:
    return os.environ.get(ENV_OFF, "") in ("", "0")


def key(parts: dict) -> str:
    """The SHA-256 of ``parts`` (JSON-able; bytes values are hashed first), order-independent."""
    def plain(v):
        if isinstance(v, (bytes, bytearray, memoryview)):
            return "sha256:" + hashlib.sha256(bytes(v)).hexdigest()
        if isinstance(v, dict):
            return {str(k): plain(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        return v
    return hashlib.sha256(json.dumps(plain(parts), sort_keys=True).encode()).hexdigest()


#: The package's layers a comparison scene's image depends on (the reports and jobs only read images).
BUILDING_LAYERS = ("core", "blender", "harness")


def source_parts(package: Path | None = None) -> dict:
    """The SHA-256 of the building layers' sources and of every shader file (``.osl``, ``.h``) in
    ``package`` (this one by default) and in the ``osl/`` folder beside it: any change to them is a
    new key, never a stale image."""
    package = package or Path(__file__).resolve().parents[1]
    files = sorted(p for d in BUILDING_LAYERS for p in (package / d).rglob("*.py"))
    files += sorted(p for folder in (package, package.parents[1] / "osl") if folder.is_dir()
                    for p in folder.rglob("*") if p.suffix in (".osl", ".h"))
    h = hashlib.sha256()
    for p in files:
        h.update(p.name.encode() + b"\0" + p.read_bytes())
    return {"sources": h.hexdigest()}


def _folder(kind: str, k: str) -> Path:
    return root() / kind / k[:2] / k


def load(kind: str, k: str) -> tuple[Path, dict] | None:
    """(the entry's folder, its record) or None when absent, unreadable or disabled."""
    if not enabled():
        return None
    d = _folder(kind, k)
    try:
        record = json.loads((d / "entry.json").read_text())
    except (OSError, ValueError):
        return None
    if not all((d / f).is_file() for f in record.get("files", [])):
        return None
    return d, record


def store(kind: str, k: str, files: dict[str, Path], record: dict) -> Path | None:
    """Copy ``files`` (name in the entry -> source path) and ``record`` in as entry ``k``;
    None when disabled or the cache folder cannot be written (a cache never fails a job)."""
    if not enabled():
        return None
    d, tmp = _folder(kind, k), None
    try:
        d.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{k[:12]}.", dir=d.parent))
        for name, src in files.items():
            shutil.copyfile(src, tmp / name)
        (tmp / "entry.json").write_text(json.dumps(dict(record, files=sorted(files)), indent=1))
        old = None
        if d.exists():  # replaced whole: the old folder moves aside first, then goes
            old = Path(tempfile.mkdtemp(prefix=f".{k[:12]}.old.", dir=d.parent))
            os.replace(d, old / "entry")
        os.replace(tmp, d)
        if old:
            shutil.rmtree(old, ignore_errors=True)
        return d
    except OSError:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        return None
