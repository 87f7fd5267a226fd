"""``perturbed-brdf verify-osl``: the OSL shader in Cycles against the numpy core, per pixel.

Renders the test-pattern scene (``harness/pattern_scene.py``) for every method x sine
approximation, from several views, and compares each pixel with ``brdf.shade`` + ``radiance``
evaluated in float32 on the same inputs. Tolerance per exponent n: ``1e-4 + n * 1e-7``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from . import refusal
from ..reports import verify_report

EPILOG = """\
Writes DIR/verify_osl.json and DIR/verify_osl.md. Exit status 0 when every case is within
tolerance with no NaN, 1 when one is not, 2 on bad arguments or a failed render.
"""

#: The material every case renders with (radiance normalised to light strength 1: the paper's
#: falloff-free lamp, whose direction the pattern gives per texel).
MATERIAL = {"diffuse_color": (0.6, 0.5, 0.4), "specular_color": (1.0, 0.9, 0.8),
            "ambient": 0.05, "strength": 1.0, "light_color": (1.0, 1.0, 1.0), "radiometry": "paper"}
TOL_ABS, TOL_PER_N = 1e-4, 1e-7
NORMAL_MAP_P99_DEG = 0.5


def tolerance(exponent: float, abs_tol: float = TOL_ABS, per_n: float = TOL_PER_N) -> float:
    return abs_tol + exponent * per_n


#: The cases of the filter-aware variants (method, sin g, sin dg, layout, filtered): the
#: pattern's shortened texels (``patterns.build``) stand for a filtered map's.
FILTERED_CASES = (("classic", "exact", "exact", "cos_sin_tilt", "toksvig"),
                  ("exact", "exact", "map", "cos_dxdy", "renormalize"),
                  ("exact", "exact", "map", "normal", "renormalize"),
                  ("exact", "exact", "map", "cos_dxdy", "toksvig"),
                  ("exact", "exact", "map", "cos_sin_tilt", "renormalize"),
                  ("exact", "cubic", "cubic", "cos_tilt", "toksvig"))


def case_list(methods, sines) -> list[tuple[str, str, str, str, str]]:
    """(method, sine for sin g, sine for sin dg, layout, filtered): every sine in both places
    with the cos_sin_tilt map, plus sin dg from the map in every layout the method can use;
    classic uses no sine (nor an offset map); then ``FILTERED_CASES`` of the methods asked."""
    from ..core import bake, choice
    out = []
    for m in methods:
        if m == "classic":
            out.append((m, "exact", "exact", "cos_sin_tilt", "none"))
            continue
        out += [(m, s, s, "cos_sin_tilt", "none") for s in sines]
        out += [(m, "exact", "map", lay, "none") for lay in bake.LAYOUTS
                if m not in choice.NEEDS_TILT or choice.has_tilt(lay)]
    return out + [c for c in FILTERED_CASES if c[0] in methods and (c[1] in sines or c[1] == "exact")]


def add_arguments(p: argparse.ArgumentParser, out: str = "out/verify-osl") -> None:
    from ..core import brdf, sines
    from ..harness import patterns
    p.add_argument("--out", default=out, help=f"output folder (created if missing; default {out})")
    p.add_argument("--methods", nargs="+", default=list(brdf.METHODS), choices=brdf.METHODS,
                   help="the methods to check (default: all)")
    p.add_argument("--sines", nargs="+", default=list(sines.SINE_NAMES), choices=sines.SINE_NAMES,
                   help="the sine approximations to check (default: all)")
    p.add_argument("--exponents", nargs="+", type=float, default=list(patterns.EXPONENTS),
                   help="Blinn-Phong exponents (default: " + " ".join(f"{e:g}" for e in patterns.EXPONENTS) + ")")
    p.add_argument("--views", nargs="+", default=list(patterns.VIEWS), choices=list(patterns.VIEWS),
                   help="camera views of the test patterns (default: all)")
    p.add_argument("--quick", action="store_true",
                   help="fewer texels and lights (what the test suite runs)")


def run(args: argparse.Namespace) -> int:
    """Entry point of the subcommand (runs bpy in this process)."""
    out = refusal.writable_folder(args.out)
    try:
        report = verify(out, backend="osl", methods=args.methods, sines=args.sines,
                        exponents=args.exponents, views=args.views, quick=args.quick)
    except (RuntimeError, ValueError) as e:  # a render failed part-way
        raise refusal.Failed(str(e)) from None
    bad = [c for c in report["cases"] if not c["pass"]]
    print(f"verify-osl: {len(report['cases']) - len(bad)}/{len(report['cases'])} cases within "
          f"tolerance, max abs error {report['max_abs_error']:.3g}; wrote {out}/verify_osl.json, .md")
    for nm in report["normal_map_node"]:
        print(f"  classic vs Blender's Normal Map node, {nm['mesh']} (TangentSign {nm['tangent_sign']:g}): "
              f"p99 {nm['p99_deg']:.3g} deg, max {nm['max_deg']:.3g} deg")
    return 1 if bad or not report["normal_map_pass"] else 0


def quick_pattern():
    """The reduced pattern the tests run: fewer texels and lights, the same hard cases."""
    return dict(angles=(0.0, 0.5, 2, 7.5, 20, 45, 70, 89), tilts=8,
                lights=((90, 0), (30, 120), (2, 0), (-5, 30), (-90, 0)))


def verify(out: Path, *, backend: str, methods, sines, exponents, views, quick: bool = False,
           stem: str = "verify_osl", tol_abs: float = TOL_ABS, tol_per_n: float = TOL_PER_N,
           extra=None) -> dict:
    """Render and compare; write ``out/<stem>.json`` and ``.md``; return the report."""
    from ..blender import runtime  # noqa: F401 - sets up bpy's paths before OpenImageIO loads
    import bpy
    from ..blender import material, node_group
    from ..harness import pattern_scene
    from ..core import io_atomic
    from ..harness import patterns
    from ..reports.machine import machine

    t0 = time.perf_counter()
    pat = patterns.build(exponents=tuple(exponents), **(quick_pattern() if quick else {}))
    if backend not in material.BACKENDS:
        raise ValueError(f"unknown backend {backend!r}")
    ps = pattern_scene.build(pat, osl=(backend == "osl"))
    links = {"LightVector": lambda tree: _light_node(tree, ps).outputs["Color"],
             "Exponent": lambda tree: _light_node(tree, ps).outputs["Alpha"]}
    mat_kw = {"Ambient": MATERIAL["ambient"], "Strength": MATERIAL["strength"],
              "DiffuseColor": MATERIAL["diffuse_color"], "SpecularColor": MATERIAL["specular_color"],
              "LightColor": MATERIAL["light_color"]}
    def make(b: str, selectors: dict):
        return material.shader_material(f"pb_verify_{b}", backend=b, offset_image=ps.images["offset"],
                                        normal_image=ps.images["normal"], closest=True,
                                        sockets={**mat_kw, **selectors}, links=links)
    # The OSL material always; for a node backend its material too, compared against the OSL
    # render (and, for the record, against the core). "nodes" builds one specialized tree per
    # case; the others switch their selectors.
    specialized = {}
    built = {b: make(b, {}) for b in dict.fromkeys(("osl", backend)) if b != "nodes"}
    mats = ps.plane.data.materials

    def render_with(b: str) -> np.ndarray:
        mats.clear()
        mats.append(built[b][0])
        ps.scene.cycles.shading_system = b == "osl"
        return pattern_scene.sc.render(ps.scene)

    rows: dict[tuple, dict] = {}
    renders = 0
    for view in views:
        V = ps.camera(view)
        r, c, valid = ps.texel_index()
        renders += 1
        front = float(V[2]) > 0
        N = (0.0, 0.0, 1.0) if front else (0.0, 0.0, -1.0)
        bsign = 1.0 if front else -1.0  # sign(cross(N, T) . dP/dv), T = +x, dP/dv = +y
        # a back face's frame turns (T = -x, B = -y): its normal is the front one's negated, as
        # Blender's Normal Map node gives it
        T = (1.0, 0.0, 0.0) if front else (-1.0, 0.0, 0.0)
        idx = (r[valid], c[valid])
        expo = pat.exponent[idx]
        for method, sg, sdg, layout, filtered in case_list(methods, sines):
            selectors = material.settings_to_sockets(method, sg, sdg, layout, radiometry=MATERIAL["radiometry"],
                                                     filtered=filtered)
            if backend == "nodes":
                key = (method, sg, sdg, layout, filtered)
                if key not in specialized:
                    specialized[key] = make("nodes", selectors)
                built["nodes"] = specialized[key]
            for mat, node in built.values():
                for k, v in selectors.items():
                    if k in node.inputs:
                        material.set_input(node, k, v)
                _use_offset_image(mat, ps, layout)
            got = render_with(backend)[valid]
            renders += 1
            core = patterns.expected(pat, method, view=V, normal=N, tangent=T, bitangent_sign=bsign,
                                     sine_g=sg, sine_dg=sdg, layout=layout, texel_index=idx,
                                     filtered=filtered, **MATERIAL)
            if backend == "osl":
                want = core
            else:
                want = render_with("osl")[valid]
                renders += 1
            err = np.abs(got.astype(np.float64) - want.astype(np.float64)).max(-1)
            err_core = np.abs(got.astype(np.float64) - core.astype(np.float64)).max(-1)
            nan = ~np.all(np.isfinite(got), -1) | ~np.all(np.isfinite(want), -1)
            for e in np.unique(expo):
                m = expo == e
                key = (method, sg, sdg, layout, filtered, float(e))
                row = rows.setdefault(key, {"method": method, "sine": sg, "sine_dg": sdg, "layout": layout,
                                            "filtered": filtered, "exponent": float(e), "max_abs_error": 0.0,
                                            "nan_count": 0, "pixels": 0, "worst_view": None,
                                            "max_abs_error_vs_core": 0.0})
                em = np.where(nan[m], 0.0, err[m])
                ec = np.where(nan[m], 0.0, err_core[m])
                row["max_abs_error_vs_core"] = max(row["max_abs_error_vs_core"], float(ec.max()) if ec.size else 0.0)
                worst = float(em.max()) if em.size else 0.0
                if worst >= row["max_abs_error"]:
                    row["max_abs_error"], row["worst_view"] = worst, view
                row["nan_count"] += int(nan[m].sum())
                row["pixels"] += int(m.sum())
        print(f"  view {view}: {len(case_list(methods, sines))} cases, "
              f"{int(valid.sum())} pixels compared", file=sys.stderr)
    normal_map = []
    if backend == "osl" and "classic" in methods:
        from ..harness import normal_map_check
        for mesh, sign in (("uv_sphere", 0.0), ("mirrored_uv", 0.0), ("mirrored_uv", 1.0)):
            normal_map.append(normal_map_check.compare(mesh, sign))
            renders += 2
    cases = list(rows.values())
    for row in cases:
        row["tolerance"] = tolerance(row["exponent"], tol_abs, tol_per_n)
        row["pass"] = bool(row["max_abs_error"] <= row["tolerance"] and row["nan_count"] == 0)
    report = {
        "backend": backend,
        "reference": "the numpy core (float32)" if backend == "osl" else "the OSL shader's render",
        "node_counts": {"/".join(k): node_group.node_count(m[1].node_tree) for k, m in specialized.items()},
        "cases": cases,
        "max_abs_error": max((c["max_abs_error"] for c in cases), default=0.0),
        "nan_count": sum(c["nan_count"] for c in cases),
        "all_pass": all(c["pass"] for c in cases),
        # classic mode vs Blender's Normal Map node (angles in degrees); the bound is on the
        # UV sphere's p99; TangentSign = 1 on mirrored UVs shows what deriving the sign buys.
        "normal_map_node": normal_map,
        "normal_map_p99_bound_deg": NORMAL_MAP_P99_DEG,
        "normal_map_pass": all(r["p99_deg"] <= NORMAL_MAP_P99_DEG for r in normal_map
                               if r["tangent_sign"] == 0.0),
        "tolerance": {"abs": tol_abs, "per_exponent": tol_per_n, "rule": "abs + n * per_exponent"},
        "views": list(views),
        "pattern": {"width": pat.shape[1], "height": pat.shape[0], "lights_deg": [list(l) for l in pat.lights],
                    "exponents": list(pat.exponents), "quick": quick},
        "material": {k: list(v) if isinstance(v, tuple) else v for k, v in MATERIAL.items()},
        "renders": renders,
        "seconds": round(time.perf_counter() - t0, 2),
        "blender": bpy.app.version_string,
        "machine": machine(),
    }
    if extra is not None:
        report.update(extra())
    out.mkdir(parents=True, exist_ok=True)
    io_atomic.atomic_write_text(out / f"{stem}.json", json.dumps(report, indent=1))
    io_atomic.atomic_write_text(out / f"{stem}.md", verify_report.to_markdown(report, stem))
    return report


def _use_offset_image(mat, ps, layout: str) -> None:
    """Point the material's offset-map texture at the pattern's map in ``layout``."""
    for n in mat.node_tree.nodes:
        if n.bl_idname == "ShaderNodeTexImage" and n.image is not None and n.image.name.startswith("pb_offset"):
            n.image = ps.images[f"offset {layout}"]


def _light_node(tree, ps):
    """The (one) image node reading the pattern's light direction and exponent."""
    for n in tree.nodes:
        if n.bl_idname == "ShaderNodeTexImage" and n.image == ps.images["light"]:
            return n
    from ..blender import material
    n = material.image_node(tree, ps.images["light"], "Light and exponent", closest=True)
    n.location = (-600, -500)
    uv = next(x for x in tree.nodes if x.bl_idname == "ShaderNodeUVMap")
    tree.links.new(uv.outputs["UV"], n.inputs["Vector"])
    return n
