"""The OSL shader's source: the sine header generated from the core's tables, and inlining.

``osl/pb_sines.h`` is *generated* from ``sines.SINE_METHODS`` (the same tables the numpy core
evaluates), so the shader cannot drift from the core: ``tests/test_osl_source.py`` fails when
the committed header differs from ``sines_header()``. Regenerate with
``python -m perturbed_brdf.core.osl_source --write``.

The shader's integer selectors are indices into the core's tuples (``selector_values``), so
the core is the one home of every name and its order.
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

from . import bake, brdf, sines

SHADER_NAME = "perturbed_brdf.osl"
STRESS_NAME = "pb_sine_stress.osl"  # benchmark only
HEADER_NAME = "pb_sines.h"
#: ``SineDg`` value meaning "read sin dg from the map" (one past the last sine method).
SINE_DG_MAP = len(sines.SINE_NAMES)
_INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"\s*$', re.M)


def shader_dir() -> Path:
    """Folder holding the shader: ``osl/`` inside the installed extension, else the repo's."""
    here = Path(__file__).resolve().parent.parent
    for d in (here / "osl", here.parent.parent / "osl"):
        if (d / SHADER_NAME).is_file():
            return d
    raise FileNotFoundError(f"{SHADER_NAME} not found beside the package ({here / 'osl'}) "
                            f"or in the repository ({here.parent.parent / 'osl'})")


def selector_values() -> dict[str, dict[str, int]]:
    """Integer value of every choice of the shader's selectors, from the core's tuples."""
    sine_dg = {n: i for i, n in enumerate(sines.SINE_NAMES)}
    sine_dg[brdf.SINE_DG_FROM_MAP] = SINE_DG_MAP
    return {
        "Method": {n: i for i, n in enumerate(brdf.METHODS)},
        "SineG": {n: i for i, n in enumerate(sines.SINE_NAMES)},
        "SineDg": sine_dg,
        "Layout": {n: i for i, n in enumerate(bake.LAYOUTS)},
        "LightType": {"sun": 0, "point": 1},
    }


def _f(x: float) -> str:
    """An OSL float literal that reads back as the same float32 value as ``x``."""
    s = repr(float(x))
    return s if ("." in s or "e" in s) else s + ".0"


def _cubic_fn(name: str, t: sines.PiecewiseCubic) -> str:
    var = "a" if t.variable == "c" else "(1.0 - a)"
    lines = [f"float pb_sine_{name}(float a)", "{", f"    float t = {var};"]
    for i, (k, c0) in enumerate(zip(t.coeffs, t.centres)):
        head = "    " if i == 0 else "    else "
        cond = f"if (t <= {_f(t.upper[i])}) " if i < len(t.upper) else ""
        x = f"(t - {_f(c0)})"
        lines.append(f"{head}{cond}{{ float x = {x}; return ((({_f(k[0])} * x + {_f(k[1])}) * x"
                     f" + {_f(k[2])}) * x + {_f(k[3])}); }}")
    lines.append("}")
    return "\n".join(lines)


def _seed_fn(name: str, t: sines.RangedSeed) -> str:
    lines = [f"float pb_sine_{name}(float a)", "{", "    float s = (1.0 - a) * (1.0 + a);",
             "    float x;"]
    for i, (a0, a1) in enumerate(t.seeds):
        head = "    " if i == 0 else "    else "
        cond = f"if (s < {_f(t.lower[i])}) " if i < len(t.lower) else ""
        lines.append(f"{head}{cond}x = {_f(a0)} + {_f(a1)} * s;")
    if t.iteration == "heron":
        lines += ["    x = (x + s / x) * 0.5;"] * t.steps + ["    return x;"]
    else:
        lines += ["    float h = 0.5 * s;"] + ["    x = x * (1.5 - h * (x * x));"] * t.steps
        lines += ["    return s * x;"]
    lines.append("}")
    return "\n".join(lines)


def _lut_fn(name: str, t: sines.Lut) -> str:
    vals = t.table(float)
    rows = [", ".join(_f(v) for v in vals[i:i + 6]) for i in range(0, len(vals), 6)]
    body = ",\n        ".join(rows)
    return (f"float pb_sine_{name}(float a)\n{{\n"
            f"    float table[{len(vals)}] = {{\n        {body} }};\n"
            f"    float x = a * {_f(t.samples - 1)};\n"
            "    int i = (int)floor(x);\n"
            "    float f = x - (float)i;\n"
            "    float t0 = table[i];\n"
            "    return t0 + f * (table[i + 1] - t0);\n}")


_HAND = {
    "exact": "float pb_sine_exact(float a)\n{\n    return sqrt((1.0 - a) * (1.0 + a));\n}",
    "heron4": ("float pb_sine_heron4(float a)\n{\n"
               "    float s = (1.0 - a) * (1.0 + a);\n"
               "    float x1 = 0.125 + 2.0 * s;\n"
               "    float x1sq = x1 * x1;\n"
               "    float r1 = x1sq + s;\n"
               "    float r2 = x1sq * s;\n"
               "    float r1sq = r1 * r1;\n"
               "    float r3 = r1sq + 4.0 * r2;\n"
               "    return (r3 * r3 * 0.125 + 2.0 * r2 * r1sq) / (x1 * r1 * r3);\n}"),
}


def sine_function(m: sines.SineMethod) -> str:
    """OSL source of ``pb_sine_<name>(a)`` for a conditioned input ``a = min(|c|, 1)``."""
    if isinstance(m.table, sines.PiecewiseCubic):
        return _cubic_fn(m.name, m.table)
    if isinstance(m.table, sines.RangedSeed):
        return _seed_fn(m.name, m.table)
    if isinstance(m.table, sines.Lut):
        return _lut_fn(m.name, m.table)
    return _HAND[m.name]


def sines_header() -> str:
    """The text of ``osl/pb_sines.h``."""
    out = ["// SPDX-License-Identifier: GPL-3.0-or-later",
           "// Sine from cosine, every method of perturbed_brdf.core.sines, in the core's order.",
           "// GENERATED by `python -m perturbed_brdf.core.osl_source --write` from the core's",
           "// tables; do not edit (tests/test_osl_source.py checks it is up to date).",
           "", "#ifndef PB_SINES_H", "#define PB_SINES_H", ""]
    for i, m in enumerate(sines.SINE_METHODS):
        out.append(f"#define PB_SINE_{m.name.upper()} {i}")
    out.append(f"#define PB_SINE_FROM_MAP {SINE_DG_MAP}")
    out.append("")
    for m in sines.SINE_METHODS:
        out += [f"// {m.name} ({m.source}): {m.summary}", sine_function(m), ""]
    out += ["// sin(arccos(|c|)) by method index; |c| > 1 is clamped like the core does.",
            "float pb_sin_from_cos(float c, int method)", "{",
            "    float a = min(abs(c), 1.0);"]
    for i, m in enumerate(sines.SINE_METHODS):
        out.append(f"    {'if' if i == 0 else 'else if'} (method == PB_SINE_{m.name.upper()})"
                   f" return pb_sine_{m.name}(a);")
    out += ["    return pb_sine_exact(a);", "}", "", "#endif", ""]
    return "\n".join(out)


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
    target = Path(__file__).resolve().parents[3] / "osl" / HEADER_NAME
    text = sines_header()
    if argv == ["--write"]:
        from .io_atomic import atomic_write_text
        atomic_write_text(target, text)
        print(f"wrote {target}")
        return 0
    if argv == ["--check"]:
        ok = target.is_file() and target.read_text(encoding="utf-8") == text
        print(f"{target}: {'up to date' if ok else 'OUT OF DATE (run with --write)'}")
        return 0 if ok else 1
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
