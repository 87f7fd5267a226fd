"""The Markdown of ``verify-osl`` and ``verify-nodes`` from their JSON (one home, so that
neither job imports the other's report code)."""
from __future__ import annotations

import json


def to_markdown(r: dict, stem: str) -> str:
    """The Markdown report of verify-osl or verify-nodes (``stem``) from its JSON."""
    lines = [f"# {stem}: {r['backend']} render against {r['reference']}",
             "",
             f"Blender {r['blender']}, {r['renders']} renders, views {', '.join(r['views'])}, "
             f"pattern {r['pattern']['width']}x{r['pattern']['height']} px, {r['seconds']} s. "
             f"Tolerance {r['tolerance']['abs']:g} + n * {r['tolerance']['per_exponent']:g}.",
             "",
             "| method | sine (g) | sine (dg) | layout | filtered | n | max abs error | tolerance | NaN | pass |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for c in r["cases"]:
        lines.append(f"| {c['method']} | {c['sine']} | {c['sine_dg']} | {c['layout']} | {c.get('filtered', 'none')} "
                     f"| {c['exponent']:g} | "
                     f"{c['max_abs_error']:.3g} | {c['tolerance']:.3g} | {c['nan_count']} | "
                     f"{'yes' if c['pass'] else '**no**'} |")
    lines += ["", f"Overall max abs error {r['max_abs_error']:.3g}; all pass: {r['all_pass']}.", ""]
    if r.get("normal_map_node"):
        lines += ["## Classic mode against Blender's Normal Map node", "",
                  "Shading normals rendered as colours from the same Image Texture node; angle "
                  "between them per pixel (degrees). TangentSign 0 derives the bitangent sign from "
                  "the UV; 1 fixes it (what a script node gets without the derivation).", "",
                  "| mesh | TangentSign | pixels | median | p99 | max |", "|---|---|---|---|---|---|"]
        for nm in r["normal_map_node"]:
            lines.append(f"| {nm['mesh']} | {nm['tangent_sign']:g} | {nm['pixels']} | {nm['p50_deg']:.3g} | "
                         f"{nm['p99_deg']:.3g} | {nm['max_deg']:.3g} |")
        lines.append("")
    if "eevee" in r or "gpu" in r:
        lines += eevee_gpu_lines(r)
    return "\n".join(lines)


def eevee_gpu_lines(r: dict) -> list[str]:
    """verify-nodes' sections: EEVEE against Cycles SVM, and the GPU devices seen."""
    lines = []
    ee = r.get("eevee")
    if ee and "closest" in ee:
        lines += ["## EEVEE against Cycles SVM", "",
                  f"{ee['scene']}, {ee['size']}x{ee['size']} px. Tolerance (Closest): max abs "
                  f"{ee['tolerance_max_abs_closest']:g}.", "",
                  "| texture interpolation | max abs | p99 abs | mean abs |", "|---|---|---|---|"]
        for k in ("closest", "linear"):
            x = ee[k]
            lines.append(f"| {k} | {x['max_abs']:.3g} | {x['p99_abs']:.3g} | {x['mean_abs']:.3g} |")
        lines.append("")
    elif ee:
        lines += ["## EEVEE", "", f"Failed: {ee.get('error')}", ""]
    g = r.get("gpu")
    if g is not None:
        lines += ["## GPU", "", f"Devices: {json.dumps(g['devices'])}. {g['note']}.", ""]
    return lines
