"""What a batch does, before it does anything: its inputs, their outputs, and what is already done.

bpy-free and Dask-free (tested without either). A batch maps each input to outputs named by the
input's stem in one folder, so a library maps one to one:

- bake: ``DIR/<stem>_offset.<ext>`` (the extension from ``--format``, EXR by default);
- convert: ``DIR/<stem>.blend``, its maps in ``DIR/<stem>_maps/``;
- compare: the report folder ``DIR/<stem>/``.

What is done already and what each task depends on: ``batch_record`` and ``batch_keys``.
"""
from __future__ import annotations

import glob
import json
import os
from dataclasses import dataclass
from pathlib import Path

from ..core.imageio import FORMATS
from .refusal import IMAGE_SUFFIXES, SCENE_SUFFIXES

KINDS = ("bake", "convert", "compare")
MANIFEST_SUFFIXES = (".txt", ".json")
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
    ok = suffixes(kind)
    with os.scandir(path) as it:  # the listing's own file types: no stat a file
        names = sorted(e.name for e in it if not e.name.startswith(".")  # hidden: temporaries, ours or others'
                       and os.path.splitext(e.name)[1].lower() in ok and e.is_file())
    base = Path(os.path.abspath(path))
    found = [base / n for n in names]
    if not found:
        raise PlanError(f"{path}: folder holds no {kind} inputs ({', '.join(suffixes(kind))})")
    return found


def real(path: str, dirs: dict) -> str:
    """``os.path.realpath`` of an absolute, normalized path, each folder resolved and listed once
    in ``dirs`` for its symbolic links (a library is a few folders of many files: ten thousand
    inputs resolved one by one took a second)."""
    parent, name = os.path.split(path)
    got = dirs.get(parent)
    if got is None:
        try:
            with os.scandir(parent) as it:
                links = {e.name for e in it if e.is_symlink()}
        except OSError:
            links = set()
        got = dirs[parent] = (os.path.realpath(parent), links)
    full = os.path.join(got[0], name)
    return os.path.realpath(full) if name in got[1] else full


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
    seen, unique, dirs = set(), [], {}
    for p in out:
        a = os.path.abspath(p)
        k = real(a, dirs)
        if k not in seen:
            seen.add(k)
            unique.append(Path(a))
    return unique


def tasks(kind: str, inputs: list[Path], out: Path, fmt: str | None = None) -> list[Task]:
    """Each input's task; refuses a batch in which two inputs would write the same output or an
    output would be an input. ``inputs`` and ``out`` are absolute (``collect`` makes them so);
    ``fmt``: bake's ``--format``."""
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
    dirs: dict[str, str] = {}
    sources = {real(str(t.src), dirs): t for t in made}
    for t in made:
        k = real(str(t.out), dirs)
        if k in by_out:
            raise PlanError(f"{by_out[k].src} and {t.src} would both write {t.out} (outputs are named by "
                            f"the input's stem); rename one or batch them into different folders")
        if k in sources:
            raise PlanError(f"{t.out}: the output of {t.src.name} would replace the input {sources[k].src}; "
                            f"choose another --out")
        by_out[k] = t
    return made


#: A Dask task bakes maps until it holds about this many bytes of input, or this many maps: a
#: 64-pixel map bakes in milliseconds, less than Dask and the record spend on a task.
CHUNK_BYTES = 8 << 20
CHUNK_TASKS = 64
#: ... and every worker gets at least this many chunks, so that the last ones balance.
CHUNKS_PER_WORKER = 4


def chunks(tasks: list[Task], workers: int, sizes: list[int]) -> list[list[Task]]:
    """The tasks grouped for Dask, in order: bakes in chunks (``CHUNK_BYTES`` of input or
    ``CHUNK_TASKS`` maps, and at least ``CHUNKS_PER_WORKER`` chunks a worker where there are
    enough maps); a convert or compare is a whole Blender session, one a chunk."""
    if not tasks or tasks[0].kind != "bake":
        return [[t] for t in tasks]
    most = max(1, min(CHUNK_TASKS, -(-len(tasks) // (max(workers, 1) * CHUNKS_PER_WORKER))))
    out, cur, held = [], [], 0
    for t, size in zip(tasks, sizes):
        if cur and (len(cur) >= most or held + size > CHUNK_BYTES):
            out.append(cur)
            cur, held = [], 0
        cur.append(t)
        held += size
    return out + ([cur] if cur else [])
