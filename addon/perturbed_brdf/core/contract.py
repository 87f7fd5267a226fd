"""The one contract between the core, the OSL shader and the node material.

Which selector number means which method, sine, layout or lamp; the shader's defaults; and
where each part of the offset map sits in each layout. Everything here is derived from the
core's own tuples (``brdf.METHODS``, ``sines.SINE_NAMES``, ``bake.LAYOUTS``), and both the
generated OSL header (``osl/pb_contract.h``, ``core.codegen``) and the node builder
(``blender/node_group.py``) read it, so no selector number is typed by hand anywhere.
"""
from __future__ import annotations

from dataclasses import dataclass

from . import bake, brdf, lamps, sines

#: Lamp types the shader evaluates itself (its ``LightType``).
LIGHT_TYPES: tuple[str, ...] = lamps.LIGHT_TYPES

#: Selector socket -> the core's names, in selector order (the value is the index).
SELECTORS: dict[str, tuple[str, ...]] = {
    "Method": brdf.METHODS,
    "SineG": sines.SINE_NAMES,
    "SineDg": sines.SINE_NAMES + (brdf.SINE_DG_FROM_MAP,),
    "Layout": tuple(bake.LAYOUTS),
    "Filtered": brdf.FILTERED,
    "LightType": LIGHT_TYPES,
    "Radiometry": lamps.RADIOMETRIES,
    "BumpCorrection": lamps.BUMP_CORRECTIONS,
}
#: The C-preprocessor prefix of each selector's constants (SineG and SineDg share PB_SINE_).
PREFIX = {"Method": "PB_METHOD", "SineG": "PB_SINE", "SineDg": "PB_SINE", "Layout": "PB_LAYOUT",
          "Filtered": "PB_FILTERED", "LightType": "PB_LIGHT", "Radiometry": "PB_RADIOMETRY",
          "BumpCorrection": "PB_BUMP"}
#: What an unconnected selector means (the shader's and the node group's defaults).
DEFAULTS = {"Method": "exact", "SineG": "exact", "SineDg": brdf.SINE_DG_FROM_MAP,
            "Layout": "cos_sin_tilt", "Filtered": "none", "LightType": "sun", "Radiometry": "blender",
            "BumpCorrection": "ggx"}
#: What each selector is, for the shader's help (followed by its numbered choices).
HELP = {"Method": "0 classic, the reference; the others perturb the angle",
        "SineG": "sin g and sin q from their cosines",
        "SineDg": "sin dg from cos dg (map: as the offset map gives it, exact where it stores none)",
        "Layout": "the offset map's channels, signed parts stored as (v + 1) / 2",
        "Filtered": "what the method knows of a filtered (mip-mapped) map: renormalize the filtered "
                    "offset (exact), or also lower the exponent by its shortening (Toksvig; classic, exact)",
        "LightType": "sun: LightVector points to the lamp; otherwise it is the lamp's position",
        "Radiometry": "blender: the lamp as Blender defines it (falloff, cone, E / pi); "
                      "paper: a falloff-free lamp of constant strength",
        "BumpCorrection": "Cycles' correction of Lambert under a shading normal (blender radiometry): "
                          "ggx from Blender 4.5, chiang in 4.2"}
#: Accepted ranges of the material's and the bake's numbers (inclusive; None: unbounded).
#: The panel's soft limits and the operators' checks read them.
LIMITS = {"exponent": (1.0, 10000.0), "ambient": (0.0, None), "strength": (1e-6, None)}


def out_of_range(name: str, v: float) -> str:
    """'' when ``v`` is a finite number within ``LIMITS[name]``, else a one-line reason."""
    lo, hi = LIMITS[name]
    if v != v or v in (float("inf"), float("-inf")):
        return f"{name} {v} is not a finite number"
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        span = f"from {lo:g} to {hi:g}" if hi is not None else f"at least {lo:g}"
        return f"{name} {v:g} is out of range: it must be {span}"
    return ""


#: The offset map's parts: map channel i < 3 is the colour's component i, 3 is its alpha.
ALPHA_CHANNEL = 3


def selector_values() -> dict[str, dict[str, int]]:
    """Integer value of every choice of every selector."""
    return {sock: {n: i for i, n in enumerate(names)} for sock, names in SELECTORS.items()}


def value(selector: str, name: str) -> int:
    """The integer of one choice; an unknown name raises ValueError listing the choices."""
    names = SELECTORS[selector]
    if name not in names:
        raise ValueError(f"unknown {selector} {name!r}; choose one of {', '.join(names)}")
    return names.index(name)


def constant(selector: str, name: str) -> str:
    """The header's name for one choice, e.g. ``PB_LAYOUT_COS_TILT``."""
    return f"{PREFIX[selector]}_{name.upper()}"


@dataclass(frozen=True)
class LayoutDecode:
    """Where a layout keeps each part of the offset (channel indices; None: not stored).

    ``tilt`` holds d = (dx, dy) encoded as (v + 1) / 2. ``scaled`` layouts store sin dg * d
    instead of the unit d: then sin dg is its length, and the exact method needs neither.
    ``cos_signed``: cos dg is stored as (v + 1) / 2 too (the normal layout's z).
    """

    name: str
    cos: int
    sin: int | None
    tilt: tuple[int, int] | None
    scaled: bool
    cos_signed: bool = False


def layout_decode(name: str) -> LayoutDecode:
    """The decode of one layout, read off ``bake.LAYOUTS``."""
    ch = bake.LAYOUTS[name]
    part = bake.cos_part(name)
    cos, sin, signed = ch.index(part), ch.index("sin") if "sin" in ch else None, part in bake.SIGNED
    for pair, scaled in ((("dx", "dy"), False), (("sdx", "sdy"), True)):
        if pair[0] in ch:
            return LayoutDecode(name, cos, sin, (ch.index(pair[0]), ch.index(pair[1])), scaled, signed)
    return LayoutDecode(name, cos, sin, None, False, signed)


def help_text(selector: str) -> str:
    """The selector's help: what it is, then ``0 name, 1 name, ...``."""
    choices = ", ".join(f"{i} {n}" for i, n in enumerate(SELECTORS[selector]))
    return f"{HELP[selector]}: {choices}"


def layouts() -> tuple[LayoutDecode, ...]:
    return tuple(layout_decode(n) for n in bake.LAYOUTS)
