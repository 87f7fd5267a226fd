"""What a material needs, decided without bpy: which sines, and whether the map can serve.

"Model only what a scene needs": a method that needs no sin g gets none; sin dg is read from
the map when it stores it; otherwise ``accuracy.auto_sine`` picks the cheapest approximation
whose worst radiance error at this exponent is within the budget.
"""
from __future__ import annotations

import math

from . import accuracy, bake, brdf, contract, footprint, sines, spread

AUTO = "AUTO"
MAP = brdf.SINE_DG_FROM_MAP
NEEDS_TILT = {"signed", "exact"}
#: The least a scene ships for each method: the map layout its variants render with.
#: sin dg read from the map ("map") needs the layout that stores it, ``STORED_SIN_LAYOUT``.
LAYOUT_FOR = {"isotropic": "cos", "signed": "cos_tilt", "exact": "cos_tilt"}
STORED_SIN_LAYOUT = "cos_sin_tilt"


def has_tilt(layout: str) -> bool:
    """Whether the layout stores the tilt direction (unit or scaled by sin dg)."""
    return contract.layout_decode(layout).tilt is not None


def layout_for(method: str, sine_dg: str) -> str | None:
    """The map layout a variant renders with (None for classic: it uses the normal map)."""
    if method == "classic":
        return None
    return STORED_SIN_LAYOUT if sine_dg == MAP else LAYOUT_FOR[method]


class ChoiceError(ValueError):
    """The request cannot be served (say why, in one line)."""


def choose_sines(method: str, layout: str | None, exponent: float, budget: float,
                 sine_g: str = AUTO, sine_dg: str = AUTO) -> tuple[str, str, dict]:
    """(sine for sin g, sine for sin dg or "map", the reasoning) for one material."""
    if method not in brdf.METHODS:
        raise ChoiceError(f"unknown method {method!r}; choose one of {', '.join(brdf.METHODS)}")
    why: dict = {"method": method, "layout": layout, "exponent": exponent, "budget": budget}
    if method == "classic":
        why["note"] = "classic normal mapping uses no sine"
        return "exact", "exact", why
    if layout not in bake.LAYOUTS:
        raise ChoiceError(f"the offset map has no known layout ({layout!r}); bake it with this add-on")
    if method in NEEDS_TILT and not has_tilt(layout):
        with_tilt = ", ".join(n for n in bake.LAYOUTS if has_tilt(n))
        raise ChoiceError(f"the {method} method needs the tilt direction; the map's layout {layout!r} has "
                          f"none (bake one of {with_tilt}, or use isotropic)")
    for name, value in (("sine", sine_g), ("offset sine", sine_dg)):
        if value != AUTO and value not in sines.SINE_NAMES and not (name == "offset sine" and value == MAP):
            raise ChoiceError(f"unknown {name} {value!r}")
    lay = contract.layout_decode(layout)
    stores_sin = lay.sin is not None or lay.scaled  # a scaled tilt's length is sin dg
    if sine_dg == MAP and not stores_sin:
        raise ChoiceError(f"sin dg from the map needs a layout with sin; {layout!r} has none")
    auto = None
    if AUTO in (sine_g, sine_dg):
        name, auto = accuracy.auto_sine(exponent, budget)
        why["auto"] = auto
    if method == "exact":
        g = "exact"
        why["sine_g"] = "the exact method needs no sin g"
    elif sine_g == AUTO:
        g = auto["chosen"]
        why["sine_g"] = f"auto: cheapest within {budget:.3g} at n = {exponent:g}"
    else:
        g = sine_g
        why["sine_g"] = "chosen by the user"
    if sine_dg == AUTO:
        dg = MAP if stores_sin else auto["chosen"]
        why["sine_dg"] = "stored in the map" if dg == MAP else f"auto: cheapest within {budget:.3g}"
    else:
        dg = sine_dg
        why["sine_dg"] = "chosen by the user"
    why.update(chosen_sine_g=g, chosen_sine_dg=dg)
    return g, dg, why


def choose_filtered(method: str, requested: str = AUTO, *, filters: bool = True,
                    max_texels_per_pixel: float | None, neighbours: dict | None = None,
                    exponent: float | None = None, unit_texels: bool = True) -> tuple[str, dict]:
    """(the ``Filtered`` choice, the reasoning) for one material: what it should know of a
    filtered map. ``filters``: the map's reads average texels (every interpolation but Closest:
    EEVEE and OSL's file textures mip-map, Linear and Cubic reads blend neighbours);
    ``max_texels_per_pixel``: the largest footprint of a pixel in the camera's view
    (``core.footprint``; None: not known); ``neighbours``: the map's neighbour spread
    (``core.spread``'s record; None: not measured) and ``exponent`` the material's.

    Auto asks for nothing where the reads average nothing. Where the map is minified (or the
    footprint is not known) exact renormalizes the filtered offset (``AUTO_FILTERED``): measured
    on the built-in scenes, never further from the truth than without (within 0.01 dB) in Cycles,
    closer in 5 of 6 in EEVEE. Where it is magnified a read blends two neighbours at most, and
    exact renormalizes when the map's most unlike neighbours would lose more of the lobe than
    ``LOBE_LOSS_LIMIT`` (``spread.lobe_loss``), else asks for nothing. The other methods are left
    as they are: classic renormalizes its normal anyway, isotropic and signed read no direction
    to renormalize. ``unit_texels`` False (an integer normal map read as its own offset map, the
    ``normal`` layout) renormalizes wherever exact can: its texels are not of unit length, as
    classic's normal is not before it normalizes."""
    allowed = tuple(f for f in brdf.FILTERED if method in brdf.FILTERED_METHODS[f])
    why: dict = {"filters": filters, "max_texels_per_pixel": max_texels_per_pixel}
    if requested != AUTO:
        if requested not in allowed:
            raise ChoiceError(f"filtered {requested!r} is not a choice for the {method} method; "
                              f"choose one of {', '.join(allowed)}")
        why["filtered"] = "chosen by the user"
        return requested, why
    auto = AUTO_FILTERED.get(method)
    if auto is None:
        why["filtered"] = ("classic renormalizes its normal anyway" if method == "classic"
                           else f"the {method} method reads no tilt to renormalize")
        return "none", why
    if not unit_texels:
        why["filtered"] = ("the map is an integer normal map, read as classic reads it: its texels are not "
                           "of unit length, and classic normalizes")
        return auto, why
    if not filters:
        why["filtered"] = "the map is read texel by texel (Closest): nothing is averaged"
        return "none", why
    if max_texels_per_pixel is not None and max_texels_per_pixel <= footprint.MINIFIED_ABOVE:
        return _magnified(auto, why, max_texels_per_pixel, neighbours, exponent)
    why["filtered"] = ("minified in the camera's view, where a filter's average of texels is shorter than one"
                       if max_texels_per_pixel is not None else
                       "no camera view to measure: the filtered offset is assumed")
    if max_texels_per_pixel is not None:
        why["filtered"] += f" (up to {max_texels_per_pixel:.3g} texels a pixel)"
    return auto, why


#: The most of the lobe's peak a blend of two neighbours may lose unrenormalized: half an 8-bit
#: level of the peak (``choose_filtered``, where a map is magnified).
LOBE_LOSS_LIMIT = 0.5 / 255


def _magnified(auto: str, why: dict, texels: float, neighbours: dict | None, exponent: float | None):
    """``choose_filtered`` where a pixel covers at most one texel: the reads blend two neighbours."""
    view = f"never minified in the camera's view (at most {texels:.2g} texels a pixel)"
    if not neighbours or exponent is None:
        why["filtered"] = view + "; the map's neighbours not measured: taken as alike"
        return "none", why
    worst = float(neighbours["max_deg"])
    loss = spread.lobe_loss(math.radians(worst), exponent)
    why.update(neighbour_max_deg=worst, lobe_loss=loss)
    if loss <= LOBE_LOSS_LIMIT:
        why["filtered"] = (f"{view}, and its neighbouring texels alike (at most {worst:.3g} degrees apart: "
                           f"a blend of two loses {loss:.2g} of the lobe at n = {exponent:g})")
        return "none", why
    why["filtered"] = (f"magnified, but neighbouring texels up to {worst:.3g} degrees apart: a Linear or "
                       f"Cubic read between them loses {loss:.2g} of the lobe at n = {exponent:g} unrenormalized")
    return auto, why


#: What auto gives each method whose map a renderer minifies (``choose_filtered``).
AUTO_FILTERED = {"exact": "renormalize"}
