"""The OSL shader's source: its generated headers, and inlining.

``osl/pb_contract.h`` (selector constants, defaults, the offset-map decode, from
``core.contract``) and ``osl/pb_sines.h`` (every sine, from ``sines.SINE_METHODS``) are
*generated* by ``core.codegen``, so the shader cannot drift from the core:
``tests/test_osl.py`` fails when a committed header differs. Regenerate with
``python -m perturbed_brdf.core.osl_source --write``.
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

from . import codegen

SHADER_NAME = "perturbed_brdf.osl"
STRESS_NAME = "pb_sine_stress.osl"  # benchmark only
HEADER_NAMES = tuple(codegen.HEADERS)
_INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"\s*$', re.M)


def shader_dir() -> Path:
    """Folder holding the shader: ``osl/`` inside the installed extension, else the repo's."""
    here = Path(__file__).resolve().parent.parent
    for d in (here / "osl", here.parent.parent / "osl"):
        if (d / SHADER_NAME).is_file():
            return d
    raise FileNotFoundError(f"{SHADER_NAME} not found beside the package ({here / 'osl'}) "
                            f"or in the repository ({here.parent.parent / 'osl'})")


def inline_includes(path: Path, _seen: set[Path] | None = None) -> str:
    """The file's text with every ``#include "x"`` next to it replaced by x's text (once)."""
    seen = set() if _seen is None else _seen
    path = path.resolve()
    seen.add(path)

    def sub(m: re.Match) -> str:
        inc = (path.parent / m.group(1)).resolve()
        if inc in seen:
            return f"// (already included: {m.group(1)})"
        if not inc.is_file():
            raise FileNotFoundError(f"{path.name}: #include \"{m.group(1)}\" not found beside it")
        return f"// ---- begin {m.group(1)} ----\n{inline_includes(inc, seen)}// ---- end {m.group(1)} ----"
    return _INCLUDE.sub(sub, path.read_text(encoding="utf-8"))


def shader_source(name: str = SHADER_NAME) -> str:
    """A shader as one self-contained text (headers inlined), as a .blend embeds it."""
    return inline_includes(shader_dir() / name)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    folder = Path(__file__).resolve().parents[3] / "osl"
    texts = {folder / name: make() for name, make in codegen.HEADERS.items()}
    if argv == ["--write"]:
        from .io_atomic import atomic_write_text
        for target, text in texts.items():
            atomic_write_text(target, text)
            print(f"wrote {target}")
        return 0
    if argv == ["--check"]:
        stale = [t for t, text in texts.items() if not t.is_file() or t.read_text(encoding="utf-8") != text]
        for t in texts:
            print(f"{t}: {'OUT OF DATE (run with --write)' if t in stale else 'up to date'}")
        return 1 if stale else 0
    print("".join(texts.values()), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
