"""Replace one generated block of README.md (or of a page in docs/): the text between ``<!-- NAME:start`` and
``<!-- NAME:end -->`` (the markers included), written atomically. Used by the scripts that
regenerate the README's tables."""
import re
import sys
from pathlib import Path

from perturbed_brdf.core.io_atomic import atomic_write_text

README = Path(__file__).resolve().parents[1] / "README.md"


def replace_block(name: str, block: str, script: str, path: Path = README) -> int:
    """Put ``block`` (its markers included) in place of ``path``'s ``name`` block (README.md or a
    page of docs/); exit status."""
    text = path.read_text()
    new, n = re.subn(rf"<!-- {name}:start.*?<!-- {name}:end -->", lambda m: block, text, flags=re.S)
    if n != 1:
        print(f"{script}: {path.name} has no {name} markers", file=sys.stderr)
        return 1
    atomic_write_text(path, new)
    print(f"{path.name} {name} block updated")
    return 0
