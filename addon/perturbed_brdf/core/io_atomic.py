"""Write files so that nothing is lost: a temporary file beside the target, then a rename.

An interrupted run leaves the old file (or none), never a partial one.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def temp_beside(target: Path, suffix: str) -> Path:
    """A new empty temporary file in ``target``'s folder (hidden, named after it), with the
    permissions a plain new file would get (mkstemp's 0600 would survive the rename and hide
    the result from other users, e.g. a render farm's)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix, dir=target.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
    finally:
        os.close(fd)
    return Path(tmp)


def temp_folder_beside(target: Path, prefix: str) -> Path:
    """A new empty hidden folder in ``target``'s folder, with a plain new folder's permissions
    (mkdtemp's 0700 would survive the rename onto ``target``)."""
    made = Path(tempfile.mkdtemp(prefix=prefix, dir=target.parent))
    os.chmod(made, 0o777 & ~_umask())
    return made


def temporaries_of(target: Path) -> list[Path]:
    """The temporary files ``temp_beside`` made for ``target`` that are still there (what a
    writer killed mid-write leaves)."""
    import glob
    target = Path(target)
    return sorted(target.parent.glob(f".{glob.escape(target.name)}.*"))


@contextlib.contextmanager
def atomic_path(target: os.PathLike | str, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it onto ``target`` on success.

    ``suffix`` keeps the extension (writers that pick the format from it need it).
    """
    target = Path(target)
    tmp_path = temp_beside(target, suffix or target.suffix)
    try:
        yield tmp_path
        os.replace(tmp_path, target)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def atomic_write_text(target: os.PathLike | str, text: str) -> None:
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")


def atomic_save_figure(fig, target: os.PathLike | str, **kwargs) -> None:
    """Save a matplotlib figure atomically."""
    with atomic_path(target) as tmp:
        fig.savefig(tmp, **{"dpi": 110, **kwargs})


def shallow_json(obj, depth: int, indent: str = "", allow_nan: bool = False) -> str:
    """JSON indented one space a level down to ``depth`` levels, each deeper value on one line:
    readable, and written by the C encoder (a record of ten thousand entries indented whole took
    the pure-Python encoder 0.7 s). A NaN or an infinity raises ``ValueError`` (JSON has neither),
    unless ``allow_nan`` writes them as Python's json module reads them back."""
    import json
    if depth == 0 or not isinstance(obj, (dict, list)) or not obj:
        return json.dumps(obj, allow_nan=allow_nan)
    inner = indent + " "
    if isinstance(obj, dict):
        items = [f"{inner}{json.dumps(str(k))}: {shallow_json(v, depth - 1, inner, allow_nan)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + indent + "}"
    return "[\n" + ",\n".join(inner + shallow_json(v, depth - 1, inner, allow_nan) for v in obj) + "\n" + indent + "]"
