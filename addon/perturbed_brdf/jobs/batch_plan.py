"""What a batch does, before it does anything: its inputs, their outputs, and what is already done.

bpy-free and Dask-free (tested without either). A batch maps each input to outputs named by the
input's stem in one folder, so a library maps one to one:

- bake: ``DIR/<stem>_offset.<ext>`` (the extension from ``--format``, EXR by default);
- convert: ``DIR/<stem>.blend``, its maps in ``DIR/<stem>_maps/``;
- compare: the report folder ``DIR/<stem>/``.

``DIR/batch.json`` records, per kind and input, the input's content key and the task's result;
an input whose key is unchanged and whose result was a success with its output still there is
not done again.
"""
from __future__ import annotations

import glob
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

from ..core.imageio import FORMATS
from ..core.io_atomic import atomic_write_text
from .refusal import IMAGE_SUFFIXES, SCENE_SUFFIXES

KINDS = ("bake", "convert", "compare")
MANIFEST_SUFFIXES = (".txt", ".json")
STATE_NAME = "batch.json"
STATE_FORMAT = 1
#: A compare's report is assembled here, then renamed onto DIR/<stem> (nothing half-written).
STAGING = ".{stem}.partial-"


class PlanError(ValueError):
    """The batch cannot start (exit 2): one line."""


@dataclass(frozen=True)
class Task:
    """One input and where its outputs go."""
    kind: str
    src: Path
    out: Path          # the output that says the task is done (file, or compare's folder)
    extra: Path | None = None  # convert: its maps folder

    @property
    def stem(self) -> str:
        return self.src.stem


def suffixes(kind: str) -> tuple[str, ...]:
    return IMAGE_SUFFIXES if kind == "bake" else SCENE_SUFFIXES


def _manifest(path: Path) -> list[str]:
    """A manifest's entries (a JSON list, or a text file with a path a line, # comments), each
    relative to the manifest's folder."""
    text = path.read_text(encoding="utf-8")
    if path.suffix.lower() == ".json":
        try:
            items = json.loads(text)
        except ValueError as e:
            raise PlanError(f"{path}: not a JSON list of paths ({e})") from None
        if not isinstance(items, list) or not all(isinstance(x, str) for x in items):
            raise PlanError(f"{path}: a JSON manifest is a list of paths")
    else:
        items = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    return [str(path.parent / x) for x in items]


def _folder(path: Path, kind: str) -> list[Path]:
    found = sorted(q for q in path.iterdir() if q.is_file() and q.suffix.lower() in suffixes(kind)
                   and not q.name.startswith("."))  # hidden: temporaries, ours or others'
    if not found:
        raise PlanError(f"{path}: folder holds no {kind} inputs ({', '.join(suffixes(kind))})")
    return found


def collect(kind: str, inputs: list[str], listed: bool = False) -> list[Path]:
    """Every input, in order, once: files, folders (their files of the kind, not recursive),
    globs (``**`` recursive) and manifests. A path on the command line that does not exist, or a
    folder, glob or manifest that gives nothing, refuses the batch; a manifest's entry that does
    not exist (``listed``) is kept, and its task fails with the reason, as a library's missing
    file should not stop the rest."""
    out: list[Path] = []
    for s in inputs:
        p = Path(s)
        if p.is_dir():
            out += _folder(p, kind)
        elif p.is_file() and p.suffix.lower() in MANIFEST_SUFFIXES and p.suffix.lower() not in suffixes(kind):
            items = _manifest(p)
            if not items:
                raise PlanError(f"{p}: the manifest lists no inputs")
            out += collect(kind, items, listed=True)
        elif glob.has_magic(s):
            hits = sorted(Path(h) for h in glob.glob(s, recursive=True) if Path(h).is_file()
                          and Path(h).suffix.lower() in suffixes(kind))
            if not hits:
                raise PlanError(f"{s}: matches no {kind} inputs ({', '.join(suffixes(kind))})")
            out += hits
        elif listed or p.exists():
            out.append(p)
        else:
            raise PlanError(f"{p}: not found")
    seen, unique = set(), []
    for p in out:
        k = os.path.realpath(p)
        if k not in seen:
            seen.add(k)
            unique.append(Path(os.path.abspath(p)))
    return unique


def tasks(kind: str, inputs: list[Path], out: Path, fmt: str | None = None) -> list[Task]:
    """Each input's task; refuses a batch in which two inputs would write the same output or an
    output would be an input. ``fmt``: bake's ``--format``."""
    ext = FORMATS[fmt][0] if fmt else ".exr"
    made: list[Task] = []
    for src in inputs:
        stem = src.stem
        if kind == "bake":
            made.append(Task(kind, src, out / f"{stem}_offset{ext}"))
        elif kind == "convert":
            made.append(Task(kind, src, out / f"{stem}.blend", out / f"{stem}_maps"))
        else:
            made.append(Task(kind, src, out / stem))
    by_out: dict[str, Task] = {}
    sources = {os.path.realpath(t.src): t for t in made}
    for t in made:
        k = os.path.realpath(t.out)
        if k in by_out:
            raise PlanError(f"{by_out[k].src} and {t.src} would both write {t.out} (outputs are named by "
                            f"the input's stem); rename one or batch them into different folders")
        if k in sources:
            raise PlanError(f"{t.out}: the output of {t.src.name} would replace the input {sources[k].src}; "
                            f"choose another --out")
        by_out[k] = t
    return made


def _gltf_resources(path: Path) -> list[Path]:
    """The files a .gltf reads beside it (buffers, images): part of what its conversion depends on."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    uris = [x.get("uri") for key in ("buffers", "images") for x in doc.get(key, []) if isinstance(x, dict)]
    return [path.parent / u for u in uris if isinstance(u, str) and not u.startswith("data:")]


def content_key(src: Path, settings: str) -> str | None:
    """The SHA-256 of the input's bytes (a .gltf's buffers and images too) and the batch's
    settings; None when the input cannot be read (its task says why)."""
    h = hashlib.sha256(settings.encode())
    files = [src] + (_gltf_resources(src) if src.suffix.lower() == ".gltf" else [])
    try:
        for f in files:
            h.update(f.name.encode() + b"\0")
            with open(f, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    h.update(block)
    except OSError:
        return None
    return h.hexdigest()


def settings_key(kind: str, job_args: list[str], versions: dict) -> str:
    """What every task's output depends on besides its input: the kind, the job's options, the
    code (every source of this package) and the versions (Blender's for convert and compare)."""
    package = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for p in sorted(package.rglob("*.py")):
        h.update(str(p.relative_to(package)).encode() + b"\0" + p.read_bytes())
    return json.dumps({"kind": kind, "args": job_args, "code": h.hexdigest(), "versions": versions}, sort_keys=True)


class State:
    """``DIR/batch.json``: per kind and input path, the key and the result of its last task."""

    def __init__(self, folder: Path):
        self.path = folder / STATE_NAME
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            data = {}
        except (OSError, ValueError) as e:
            raise PlanError(f"{self.path}: unreadable ({e}); move it away to start the batch afresh") from None
        if data and data.get("format") != STATE_FORMAT:
            raise PlanError(f"{self.path}: written by another version of this tool (format "
                            f"{data.get('format')!r}); move it away to start afresh")
        self.data = data or {"format": STATE_FORMAT, "kinds": {}}

    def entry(self, kind: str, src: Path) -> dict | None:
        return self.data["kinds"].get(kind, {}).get(str(src))

    def done(self, task: Task, key: str | None) -> bool:
        """Whether the task was done with this key and its output is still there."""
        e = self.entry(task.kind, task.src)
        return bool(key and e and e.get("key") == key and e["result"].get("ok") and task.out.exists())

    def record(self, task: Task, key: str | None, result: dict, write: bool = True) -> None:
        """Keep a task's result; ``write``: write the file now (atomically), else at ``flush``."""
        self.data["kinds"].setdefault(task.kind, {})[str(task.src)] = {"key": key, "result": result}
        if write:
            self.flush()

    def flush(self) -> None:
        atomic_write_text(self.path, json.dumps(self.data, indent=1))
