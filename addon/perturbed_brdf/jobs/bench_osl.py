"""``perturbed-brdf bench-osl``: speed against error inside Cycles (OSL, CPU).

A shading-dominated scene: an orthographic camera over a plane that fills the frame, camera
rays only, emission, a fixed thread count. Every variant is measured by the timing protocol
(``harness.timing``: sweeps over three sample counts on the wall and CPU clocks, in bracketed
pairs with each variant's reference, more pairs within ``--time-budget``; the machine's load
recorded). Reported: the per-sample cost's ratio to classic normal mapping in the same run
with its 95 % interval (and the end-to-end ratio), and the ratio *net of the texture fetch*
(each variant minus a material that only fetches the same map, over the same for classic).
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import refusal
from .refusal import Refused
from ..core import choice
from ..reports.machine import load_sentence, machine
EPILOG = """\
Writes DIR/bench_osl.json and DIR/bench_osl.md. Timings are of this machine only; compare
ratios within one run.
"""
FORMATS = ("exr", "exr-half", "png16", "png8")
LIGHT = (0.3, 0.2, 0.93)
EXPONENT = 50.0
TIME_BUDGET_S = 420.0
SUFFIX = {"osl": "", "svm": " svm", "svm_generic": " svm-generic"}
#: The generic group's rows: the variants the specialized trees are measured against.
GENERIC_ROWS = ("classic", "exact/map", "isotropic/lut", "isotropic/cubic", "isotropic/rsqrt2")


@dataclass
class Variant:
    name: str
    kind: str  # "method", "fetch", "constant", "stress"
    method: str | None = None
    sine: str | None = None
    sine_dg: str | None = None
    layout: str | None = None  # "normal" for the classic normal map
    format: str | None = None
    repeat: int | None = None  # stress: evaluations per shading point
    #: "osl" (script node, OSL shading system), "svm" (the node tree built for the variant, SVM)
    #: or "svm_generic" (the switchable node group, SVM)
    backend: str = "osl"
    normal_node: bool = False  # classic on SVM through Blender's Normal Map node
    #: "paper" (the method's own rows) or "blender" (the lamp as Blender defines it, --lamp-cost)
    radiometry: str = "paper"
    measurements: list = field(default_factory=list)  # harness.timing.Measurement, one per repeat

    def median(self, figure: str = "end_to_end", clock: str = "wall") -> float:
        vals = [m.value(figure, clock) for m in self.measurements]
        return statistics.median(vals) if vals else float("nan")

    @property
    def reference(self) -> str:
        """The variant this one's ratio is to: classic in the same format and shading system
        (the specialized classic tree for both node kinds)."""
        return f"classic {self.format or 'exr'}" + ("" if self.backend == "osl" else SUFFIX["svm"])


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..core import brdf, sines
    p.add_argument("--out", default="out/bench-osl", help="output folder (created if missing; default out/bench-osl)")
    p.add_argument("--size", type=int, default=512, help="render width = height (default 512)")
    p.add_argument("--samples", type=int, default=16, help="samples per pixel (default 16)")
    p.add_argument("--repeats", type=int, default=None,
                   help="a fixed number of pairs per variant (default: adaptive, at least 2, until every ratio's "
                        "95 %% interval is within 3 %% or --time-budget is spent)")
    p.add_argument("--time-budget", type=float, default=TIME_BUDGET_S, metavar="S",
                   help=f"seconds for the timed renders (default {TIME_BUDGET_S:g})")
    p.add_argument("--threads", type=int, default=2, help="render threads, fixed (default 2)")
    p.add_argument("--map-size", type=int, default=1024, help="offset/normal map size (default 1024)")
    p.add_argument("--methods", nargs="+", default=list(brdf.METHODS), choices=brdf.METHODS,
                   help="the methods to time (default: all)")
    p.add_argument("--sines", nargs="+", default=list(sines.SINE_NAMES), choices=sines.SINE_NAMES,
                   help="the sine approximations to time (default: all)")
    p.add_argument("--formats", nargs="+", default=list(FORMATS), choices=FORMATS,
                   help="map storage formats for the storage table (default all)")
    p.add_argument("--stress", type=int, default=33,
                   help="sine evaluations per shading point in the stress mode (default 33; 0 = off)")
    p.add_argument("--no-svm", action="store_true",
                   help="skip the node-group material on Cycles SVM (timed against OSL in the same run)")
    p.add_argument("--eevee-compile", action="store_true",
                   help="also time EEVEE's shader compile of the specialized and generic node materials "
                        "(" + ", ".join(EEVEE_ROWS) + "; about a minute each under software GL)")
    p.add_argument("--lamp-cost", action="store_true",
                   help="also time classic and exact/map with the lamp as Blender defines it (a sun: "
                        "1/pi and the bump correction), against the paper's lamp in the same run")
    p.add_argument("--instructions", action="store_true",
                   help="also count the instructions each method row executes per pixel sample with Valgrind's "
                        "callgrind (an instruction count, not time; one counted process a backend, its rows "
                        "in turn, two processes at a time; narrow with --methods, --sines, --formats)")
    p.add_argument("--quick", action="store_true", help="tiny renders, one repeat (for tests)")


def run(args: argparse.Namespace) -> int:
    for name in ("size", "samples", "repeats", "threads", "map_size", "time_budget"):
        value = getattr(args, name)
        if value is not None and not value >= 1:
            raise Refused(f"--{name.replace('_', '-')} must be at least 1")
    if args.quick:  # a few samples: the per-sample figure needs more than the 1-sample render
        args.size, args.samples, args.repeats, args.map_size = 64, 4, 1, 128
    refusal.writable_folder(args.out)
    try:
        r = bench(Path(args.out), size=args.size, samples=args.samples, repeats=args.repeats,
                  time_budget_s=args.time_budget,
                  threads=args.threads, map_size=args.map_size, methods=args.methods,
                  sines=args.sines, formats=args.formats, stress=args.stress, svm=not args.no_svm,
                  eevee_compile=args.eevee_compile, lamp_cost=args.lamp_cost, instructions=args.instructions)
    except (RuntimeError, ValueError) as e:  # the benchmark failed part-way
        raise refusal.Failed(str(e)) from None
    print(f"bench-osl: {len(r['variants'])} variants, {r['timing']['rounds']} rounds of pairs in {r['seconds']:.0f} s; "
          f"wrote {args.out}/bench_osl.json, .md")
    if r["timing"]["load"]["busy"]:
        print(f"bench-osl: the machine was busy while timing (others used up to "
              f"{100 * r['timing']['load']['others_share_max']:.0f} % of the CPUs)", file=sys.stderr)
    return 0


def height_field(n: int) -> np.ndarray:
    """Analytic relief for the benchmark maps: rings and ripples, every tilt present."""
    y, x = (np.mgrid[0:n, 0:n] + 0.5) / n
    r = np.hypot(x - 0.5, y - 0.5)
    return (0.5 + 0.3 * np.sin(40 * r) + 0.1 * np.sin(2 * np.pi * 9 * x) * np.sin(2 * np.pi * 7 * y)).astype(np.float32)


def make_maps(folder: Path, size: int, formats) -> dict[tuple[str, str], Path]:
    """Baked maps: (layout or "normal", format) -> file."""
    from ..core import bake, imageio
    src = folder / "height.exr"
    imageio.write_image(src, height_field(size))
    ext = {f: imageio.FORMATS[f][0] for f in formats}
    maps = {}
    for fmt in formats:
        for layout in MAP_LAYOUTS:
            dst = folder / f"{layout}_{fmt}{ext[fmt]}"
            nout = folder / f"normal_{fmt}{ext[fmt]}" if layout == "cos" else None
            opts = bake.BakeOptions(source="height", strength=8.0, layout=layout, format=fmt)
            bake.bake_file(src, dst, opts, normal_out=nout)
            maps[(layout, fmt)] = dst
            if nout:
                maps[("normal", fmt)] = nout
    return maps


#: The layouts the variants render with (the fetch-only rows read each).
MAP_LAYOUTS = ("cos", "cos_tilt", "cos_sin_tilt", "cos_dxdy")


def variants(methods, sines, formats, stress: int, svm: bool = True, lamp_cost: bool = False) -> list[Variant]:
    out: list[Variant] = [Variant("constant", "constant")]
    main = "exr" if "exr" in formats else formats[0]

    def method_rows(fmt: str, backend: str, sine_list) -> list[Variant]:
        sfx = SUFFIX[backend]
        rows = []
        if "classic" in methods:
            rows.append(Variant(f"classic {fmt}{sfx}", "method", "classic", "exact", "exact", "normal", fmt,
                                backend=backend))
        if "exact" in methods:
            for layout in ("cos_sin_tilt", "cos_dxdy"):
                tag = "" if layout == "cos_sin_tilt" else f" {layout}"
                rows.append(Variant(f"exact/map{tag} {fmt}{sfx}", "method", "exact", "exact", "map", layout, fmt,
                                    backend=backend))
        for m in ("isotropic", "signed", "exact"):
            if m in methods:
                for s in (sine_list if m == "isotropic" or backend == "osl" else ["exact"]):
                    rows.append(Variant(f"{m}/{s} {fmt}{sfx}", "method", m, s, s, choice.LAYOUT_FOR[m], fmt,
                                        backend=backend))
        return rows
    for fmt in formats:
        for layout in ("normal",) + MAP_LAYOUTS:
            out.append(Variant(f"fetch {layout} {fmt}", "fetch", layout=layout, format=fmt))
        out += method_rows(fmt, "osl", sines if fmt == main else ["exact"])
    if svm:  # the node materials on SVM, main format: the same rows, timed in the same run
        out.append(Variant("constant svm", "constant", backend="svm"))
        for layout in ("normal",) + MAP_LAYOUTS:
            out.append(Variant(f"fetch {layout} {main} svm", "fetch", layout=layout, format=main, backend="svm"))
        out += method_rows(main, "svm", sines)
        if "classic" in methods:  # what a node-material user builds for normal mapping
            out.append(Variant(f"classic normal-map-node {main} svm", "method", "classic", "exact", "exact",
                               "normal", main, backend="svm", normal_node=True))
        out += [v for v in method_rows(main, "svm_generic", sines)
                if v.name.split(" ")[0] in GENERIC_ROWS]
    if lamp_cost:  # the same rows with Blender's lamp: what "As Blender" costs over the paper's
        for backend in ("osl",) + (("svm",) if svm else ()):
            for v in method_rows(main, backend, ["exact"]):
                if v.name.split(" ")[0] in ("classic", "exact/map"):
                    v.name, v.radiometry = f"{v.name} blender-lamp", "blender"
                    out.append(v)
    if stress:
        for s in sines:
            for k in (1, stress):
                out.append(Variant(f"stress {s} x{k}", "stress", sine=s, layout="cos", format=main, repeat=k))
    return out


#: The counted renders' size and map size (``harness.instructions``): small, since every
#: instruction is counted under Valgrind; the count per pixel sample does not depend on either.
COUNT_SIZE, COUNT_MAP_SIZE = 64, 64


def count_instructions(vs: list[Variant], rows: list[dict], work: Path, *, methods, sines, formats, svm: bool,
                       lamp_cost: bool) -> dict:
    """Instructions per pixel sample of every method row in the first format (callgrind), each
    also as a ratio to classic in the same shading system; added to ``rows``; returns the record."""
    from ..harness import instructions
    main = formats[0]
    todo = [v for v in vs if v.kind == "method" and v.format == main]
    if not instructions.valgrind():
        print(f"bench-osl: {instructions.MISSING}", file=sys.stderr)
        return {"error": instructions.MISSING}
    # One counted process a backend, its rows in turn: one start-up for all. The generic group
    # has its own: a built tree counted after it in one process counted 1.6e-3 more (persistent
    # data keeps the kernel features the group turned on); after another built tree, the same to
    # 2e-5. Blender's Normal Map node goes last of its system's rows, lest its node do as much.
    groups: dict[str, list[Variant]] = {}
    for v in sorted(todo, key=lambda v: bool(v.normal_node)):
        groups.setdefault(v.backend, []).append(v)
    done = [0]

    def step(key, r):
        done[0] += len(r)
        print(f"\rbench-osl: counted {done[0]}/{len(todo)} rows ", end="", file=sys.stderr, flush=True)
    kw = dict(size=COUNT_SIZE, map_size=COUNT_MAP_SIZE, methods=methods, sines=sines, formats=formats, svm=svm,
              lamp_cost=lamp_cost)
    tasks = {k: count_task([(v.name, None) for v in g], **kw) for k, g in groups.items()}
    by_group = instructions.many_variants(tasks, {k: [v.name for v in g] for k, g in groups.items()}, COUNT_COMMAND,
                                          work=work, jobs=2, on_done=step)
    counts = {name: c for g in by_group.values() for name, c in g.items()}
    print(file=sys.stderr)
    by = {r["name"]: r for r in rows}
    for name, c in counts.items():
        if "per_sample" in c:
            by[name]["instructions_per_sample"] = c["per_sample"]
    for v in todo:
        ref = by.get(v.reference) if v.backend == "osl" else by.get(f"classic {main}" + SUFFIX[v.backend])
        row = by[v.name]
        if ref and ref.get("instructions_per_sample") and row.get("instructions_per_sample"):
            row["instructions_ratio"] = row["instructions_per_sample"] / ref["instructions_per_sample"]
    return {"counts": counts, "size": COUNT_SIZE, "map_size": COUNT_MAP_SIZE,
            "samples": [instructions.LOW, instructions.HIGH], "tool": instructions.TOOL,
            "note": instructions.NOTE}


#: The counted process: ``python -m perturbed_brdf.jobs.bench_osl TASK.json`` renders one row once.
COUNT_COMMAND = [sys.executable, "-m", "perturbed_brdf.jobs.bench_osl"]


def count_task(rows: list[tuple[str, float | None]], *, size: int, map_size: int, methods, sines, formats,
               svm: bool, lamp_cost: bool = False) -> dict:
    """The task of one counted process: ``rows`` of one shading system, each (variant name,
    exponent or None for bench-osl's own), each Variant rebuilt from the same arguments; counted
    in turn by ``harness.instructions.counted_variants`` (``instructions.many_variants``): one
    start-up and one switch of the instrumentation for all."""
    return {"rows": [[n, e] for n, e in rows], "size": size, "map_size": map_size, "methods": list(methods),
            "sines": list(sines), "formats": list(formats), "svm": svm, "lamp_cost": lamp_cost}


def bench_scene(*, size: int, samples: int, threads: int, osl: bool):
    """The benchmark's scene: an orthographic camera over a plane that fills the frame;
    returns (scene, the plane's mesh)."""
    from ..harness import scene as sc
    scene = sc.reset()
    sc.cycles_settings(scene, osl=osl, samples=samples, threads=threads, width=size, height=size,
                       filter_width=1.5)
    mesh = sc.uv_plane(scene, "Plane").data
    sc.ortho_camera(scene, location=(0, 0, 5), rotation_deg=(0, 0, 0), scale=2.0)
    return scene, mesh


def count_render(task_file: str) -> int:
    """The counted process (``harness.instructions``): the bench scene on one thread, every row's
    material in a slot of the plane from the start (compiled in the uninstrumented warm-up), then
    each row's counted renders in turn (``count_task``)."""
    task = json.loads(Path(task_file).read_text())
    from ..blender import bpy_import
    bpy = bpy_import.one_thread()  # no idle worker's spinning in the count
    from ..blender import runtime  # noqa: F401 - bpy's paths first
    from ..blender import wiring
    from ..harness import instructions
    vs = {v.name: v for v in variants(task["methods"], task["sines"], task["formats"], 0, task["svm"],
                                      task.get("lamp_cost", False))}
    rows = [(vs[n], e) for n, e in task["rows"]]
    osl = {v.backend == "osl" for v, _ in rows}
    if len(osl) != 1:
        raise ValueError("the rows of one counted process render in one shading system")
    scene, mesh = bench_scene(size=task["size"], samples=1, threads=1, osl=osl.pop())
    with tempfile.TemporaryDirectory(prefix="pb_count_") as tmp:
        images = load_maps(make_maps(Path(tmp), task["map_size"],
                                     sorted({v.format or task["formats"][0] for v, _ in rows})))
        for v, e in rows:
            mesh.materials.append(material_for(v, images, e or EXPONENT))
            # the plane is no lamp: its emission lights nothing here (sampled as one, Auto, it
            # cost 17-18 instructions a sample of every row)
            mesh.materials[-1].cycles.emission_sampling = "NONE"
        wiring.freeze_drivers(mesh.materials)  # a driven material compiles again every render

        def show(i):
            def put():
                mesh.polygons.foreach_set("material_index", [i] * len(mesh.polygons))
                mesh.update()
            return put
        instructions.counted_variants(scene, bpy.ops.render.render, [show(i) for i in range(len(rows))])
    return 0


def load_maps(maps: dict) -> dict:
    """``make_maps``' files as Blender images (Non-Color, channels packed), by the same keys."""
    import bpy
    images = {}
    for key, path in maps.items():
        img = bpy.data.images.load(str(path))
        img.colorspace_settings.name = "Non-Color"
        img.alpha_mode = "CHANNEL_PACKED"
        images[key] = img
    return images


def material_for(v: Variant, images: dict, exponent: float = EXPONENT):
    from ..blender import material, runtime
    from ..core import contract, osl_source
    if v.kind == "method":
        img = images[(v.layout, v.format)]
        kw = {"normal_image": img} if v.method == "classic" else {"offset_image": img}
        sockets = material.settings_to_sockets(v.method, v.sine, v.sine_dg,
                                               layout=v.layout if v.method != "classic" else "cos_sin_tilt",
                                               LightVector=LIGHT, Exponent=exponent, TangentSign=1.0,
                                               radiometry=v.radiometry)
        backend = {"osl": "osl", "svm": "nodes", "svm_generic": "nodes_generic"}[v.backend]
        mat, _ = material.shader_material(v.name, backend=backend, sockets=sockets, normal_node=v.normal_node,
                                          **kw)
        return mat
    mat, tree = material.new_material(v.name)
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    if v.kind == "stress":
        node = runtime.script_node(tree, osl_source.shader_source(osl_source.STRESS_NAME), "pb_sine_stress.osl",
                                   name="Sine stress")
        node.inputs["Sine"].default_value = contract.selector_values()["SineG"][v.sine]
        node.inputs["Repeat"].default_value = v.repeat
        tex = material.image_node(tree, images[(v.layout, v.format)], "map")
        tree.links.new(tex.outputs["Color"], node.inputs["OffsetMap"])
        tree.links.new(node.outputs["Emission"], out.inputs["Surface"])
        return mat
    em = tree.nodes.new("ShaderNodeEmission")
    if v.kind == "fetch":
        tex = material.image_node(tree, images[(v.layout, v.format)], "map")
        tree.links.new(tex.outputs["Color"], em.inputs["Color"])
    else:
        em.inputs["Color"].default_value = (0.5, 0.4, 0.3, 1.0)
    tree.links.new(em.outputs["Emission"], out.inputs["Surface"])
    return mat


def bench(out: Path, *, size: int, samples: int, repeats: int | None, threads: int, map_size: int,
          methods, sines, formats, stress: int, svm: bool = True, time_budget_s: float = TIME_BUDGET_S,
          eevee_compile: bool = False, lamp_cost: bool = False, instructions: bool = False) -> dict:
    from ..blender import runtime  # noqa: F401 - bpy's OpenImageIO first
    import bpy
    from ..harness import scene as sc
    from ..core import io_atomic
    from ..harness import timing

    t0 = time.perf_counter()
    vs = variants(methods, sines, formats, stress, svm, lamp_cost)
    with tempfile.TemporaryDirectory(prefix="pb_bench_") as tmp:
        maps = make_maps(Path(tmp), map_size, formats)
        scene, mesh = bench_scene(size=size, samples=samples, threads=threads, osl=True)
        images = load_maps(maps)
        mats = {v.name: material_for(v, images) for v in vs}
        by = {v.name: v for v in vs}
        done = [0]

        def measure_one(name, warm_up):
            mesh.materials.clear()
            mesh.materials.append(mats[name])
            scene.cycles.shading_system = by[name].backend == "osl"  # the node kinds render on SVM
            return sc.sweep(scene, warm_up)

        def step():
            done[0] += 1
            el = time.perf_counter() - t0
            print(f"\rbench-osl: {done[0]} renders, {el:4.0f} s of a {time_budget_s:g} s budget ",
                  end="", file=sys.stderr, flush=True)
        ms, info = timing.run_pairs([v.name for v in vs], measure_one, lambda n: _reference(n, by, vs),
                                    budget_s=time_budget_s, pairs=repeats, on_step=step)
        print(file=sys.stderr)
        for v in vs:
            v.measurements = ms[v.name]
        from ..blender import node_group
        counts = {v.name: node_group.node_count(mats[v.name].node_tree) for v in vs
                  if v.kind == "method" and v.backend != "osl"}
        report = summarize(vs, formats, evals_per_pass=size * size * samples, node_counts=counts)
        report["node_counts"] = counts
        if eevee_compile:
            report["eevee_compile"] = eevee_compile_times(scene, mesh, {
                v.name: mats[v.name] for v in vs if v.kind == "method" and v.backend != "osl"
                and v.name.split(" ")[0] in EEVEE_ROWS and not v.normal_node})
        report["timing"] = dict(info, primary_clock=report["primary_clock"],
                                failed=info.get("failed", {}))
        if instructions:
            report["instructions"] = count_instructions(vs, report["variants"], Path(tmp) / "count",
                                                        methods=methods, sines=sines, formats=formats, svm=svm,
                                                        lamp_cost=lamp_cost)
    report.update({
        "seconds": round(time.perf_counter() - t0, 1),
        "settings": {"size": size, "samples": samples, "repeats": repeats, "time_budget_s": time_budget_s,
                     "threads": threads, "map_size": map_size, "exponent": EXPONENT, "light": list(LIGHT),
                     "statistic": timing.STATISTIC, "order": timing.ORDER,
                     "shading_system": "OSL", "device": "CPU"},
        "blender": bpy.app.version_string,
        "machine": machine(),
    })
    out.mkdir(parents=True, exist_ok=True)
    io_atomic.atomic_write_text(out / "bench_osl.json", json.dumps(report, indent=1))
    io_atomic.atomic_write_text(out / "bench_osl.md", to_markdown(report))
    return report




#: The materials --eevee-compile times (specialized and generic), by variant name stem.
EEVEE_ROWS = ("classic", "exact/map", "isotropic/cubic")


def eevee_compile_times(scene, mesh, mats: dict) -> dict:
    """EEVEE's cost of a material's first use, per material, in the given order: the time of
    its first two renders (EEVEE compiles while rendering) minus the same for a plain
    emission material rendered before them all (the engine's own shaders). Under software GL
    this is CPU work."""
    import bpy
    from ..blender import material, runtime
    keep = (scene.render.engine, scene.render.resolution_x, scene.render.resolution_y)
    scene.render.engine = runtime.eevee_engine()
    scene.render.resolution_x = scene.render.resolution_y = 32
    plain, tree = material.new_material("pb_eevee_plain")
    em, out = tree.nodes.new("ShaderNodeEmission"), tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(em.outputs["Emission"], out.inputs["Surface"])

    def first_use(mat) -> float:
        mesh.materials.clear()
        mesh.materials.append(mat)
        t = time.perf_counter()
        for _ in range(2):
            bpy.ops.render.render(write_still=False)
        return time.perf_counter() - t
    out_: dict = {}
    try:
        base = first_use(plain)
        base = min(base, first_use(plain))  # the second time: the plain material itself cached
        out_["plain_s"] = round(base, 3)
        for name, mat in mats.items():
            t = first_use(mat)
            out_[name] = {"first_use_s": round(t, 3), "compile_s": round(max(t - base, 0.0), 3)}
    except RuntimeError as e:  # no GL context: say so, keep what was measured
        out_["error"] = str(e).splitlines()[0]
    finally:
        scene.render.engine, scene.render.resolution_x, scene.render.resolution_y = keep
    return out_


def _reference(name: str, by: dict[str, Variant], vs: list[Variant]) -> str:
    """The variant ``name``'s ratio is to: its classic twin, or the first variant when the run
    has no such classic (e.g. ``--methods`` without classic)."""
    ref = by[name].reference
    return ref if ref in by else vs[0].name


def summarize(vs: list[Variant], formats, evals_per_pass: int, node_counts: dict | None = None) -> dict:
    """Ratios (per-sample cost on the steadier clock, with intervals; end to end beside it),
    net-of-fetch ratios, SVM over OSL, and the stress slopes."""
    from ..core import accuracy
    from ..harness import timing
    by = {v.name: v for v in vs}
    node_counts = node_counts or {}
    groups: dict[str, dict] = {}
    for v in vs:
        ref = _reference(v.name, by, vs)
        groups.setdefault(ref, {ref: by[ref].measurements})[v.name] = v.measurements
    per_group = [timing.ratios(group, ref) for ref, group in groups.items()]
    rs = {}
    for ratios in per_group:  # a reference is also in its own group (ratio 1): keep the first
        rs.update({k: x for k, x in ratios.items() if k not in rs})
    clock = timing.primary_clock(per_group)

    def cost(v):
        return v.median("per_sample", clock)
    rows = []
    for v in vs:
        row = {"name": v.name, "kind": v.kind, "backend": v.backend, "method": v.method, "sine": v.sine,
               "sine_dg": v.sine_dg, "layout": v.layout, "format": v.format, "repeat": v.repeat,
               "measurements": [m.to_json() for m in v.measurements],
               "times_s": [round(m.value("end_to_end", "wall"), 4) for m in v.measurements], "median_s": v.median(),
               f"per_sample_{clock}_median_s": cost(v)}
        if v.kind in ("method", "fetch", "constant") and v.backend != "osl":
            base = v.name[:-len(SUFFIX[v.backend])]
            for key, twin in (("ratio_svm_to_osl", by.get(base)), ("ratio_to_specialized", by.get(base + SUFFIX["svm"])),
                              ("ratio_to_normal_map_node", by.get(f"classic normal-map-node {v.format} svm"))):
                if twin and twin is not v and cost(twin) > 0 and cost(v) > 0:
                    row[key] = cost(v) / cost(twin)
            if v.kind == "method" and v.backend == "svm":
                row["nodes"] = node_counts.get(v.name)
        if v.kind == "method":
            sfx = SUFFIX["svm"] if v.backend != "osl" else ""
            classic, fetch = by.get(f"classic {v.format}{sfx}"), by.get(f"fetch {v.layout} {v.format}{sfx}")
            fetch_n = by.get(f"fetch normal {v.format}{sfx}")
            r = rs.get(v.name, {})
            if classic and r.get(f"per_sample_{clock}"):
                main, e2e = r[f"per_sample_{clock}"], r.get(f"end_to_end_{clock}")
                row["ratio_to_classic"] = main["ratio"]
                row["ratio_interval"] = [main["low"], main["high"]]
                row["timing"] = r
                if e2e:
                    row["end_to_end_ratio"] = e2e["ratio"]
            if classic and fetch and fetch_n:
                denom = cost(classic) - cost(fetch_n)
                row["net_s_per_sample"] = cost(v) - cost(fetch)
                row["net_ratio_to_classic_math"] = (cost(v) - cost(fetch)) / denom if denom > 0 else None
        rows.append(row)
    stress = []
    ks = sorted({v.repeat for v in vs if v.kind == "stress"})
    if len(ks) == 2:
        for s in dict.fromkeys(v.sine for v in vs if v.kind == "stress"):
            lo, hi = by[f"stress {s} x{ks[0]}"], by[f"stress {s} x{ks[1]}"]
            per_pass = (hi.median() - lo.median()) / (ks[1] - ks[0])
            stress.append({"sine": s, "seconds_per_extra_eval_pass": per_pass,
                           "wall_ns_per_eval": per_pass / evals_per_pass * 1e9})
        ex = next((x for x in stress if x["sine"] == "exact"), None)
        for x in stress:
            if ex and ex["seconds_per_extra_eval_pass"] > 0:
                x["ratio_to_exact"] = x["seconds_per_extra_eval_pass"] / ex["seconds_per_extra_eval_pass"]
            if x["sine"] in accuracy.PAPER_CYCLES:
                x["paper_ratio_to_exact"] = accuracy.PAPER_CYCLES[x["sine"]] / accuracy.PAPER_CYCLES["exact"]
    return {"variants": rows, "stress": stress, "stress_repeats": ks, "formats": list(formats),
            "primary_clock": clock}


def to_markdown(r: dict) -> str:
    from ..harness.timing import sample_counts
    s = r["settings"]
    m = r["machine"]
    lines = ["# bench-osl: speed against error inside Cycles (OSL, CPU)", "",
             f"{m['cpu']}, {s['threads']} threads, Blender {r['blender']}; {s['size']}x{s['size']} px, "
             f"{s['samples']} spp, camera rays only, maps {s['map_size']}^2; {r['timing']['rounds']} "
             f"rounds of bracketed pairs ({r['timing']['stopped']}); {r['seconds']:.0f} s in all.", "",
             load_sentence(r["timing"]["load"]), "",
             f"`ratio` is the per-sample cost (the slope of a line through renders at {', '.join(map(str, sample_counts(s['samples'])))} spp) "
             f"on the {r['primary_clock']} clock over classic normal mapping's (same map format, same run), "
             "with its 95 % interval; `end to end` is the whole render's ratio; "
             "`net ratio` subtracts from each a material that only fetches the same map: the cost "
             "of the method's math over the cost of classic's math. `median s` is the end-to-end wall time.", "",
             "Rows ending in `svm` are the node material built for that variant (only the nodes it "
             "evaluates), on Cycles SVM; `svm-generic` rows are the switchable group. Their ratios "
             "are to SVM's specialized classic; `svm/osl` is the per-sample cost over the same row's "
             "OSL cost, `/spec.` over the specialized tree's, `/NM node` over classic built from "
             "Blender's Normal Map node feeding the same lighting nodes (what a node-material user "
             "builds); `nodes` counts the nodes a render evaluates at most.", "",
             "| variant | map | median s | ratio | end to end | net ratio | svm/osl | /spec. | /NM node | nodes |",
             "|---|---|---|---|---|---|---|---|---|---|"]

    def num(v, key, digits=3):
        return f"{v[key]:.{digits}f}" if v.get(key) is not None else ""
    for v in r["variants"]:
        if v["kind"] in ("method", "fetch", "constant"):
            iv = v.get("ratio_interval")
            ratio = f"{v['ratio_to_classic']:.3f} [{iv[0]:.3f}, {iv[1]:.3f}]" if "ratio_to_classic" in v else ""
            lines.append(f"| {v['name']} | {v['layout'] or ''} {v['format'] or ''} | {v['median_s']:.3f} | "
                         f"{ratio} | {num(v, 'end_to_end_ratio')} | {num(v, 'net_ratio_to_classic_math', 2)} | "
                         f"{num(v, 'ratio_svm_to_osl')} | {num(v, 'ratio_to_specialized')} | "
                         f"{num(v, 'ratio_to_normal_map_node')} | {v.get('nodes') or ''} |")
    ic = r.get("instructions")
    if ic:
        lines += ["", "## Instructions executed per pixel sample (Valgrind's callgrind)", ""]
        if "error" in ic:
            lines.append(f"Not counted: {ic['error']}.")
        else:
            lines += [f"{ic['note']} {ic['size']}x{ic['size']} px, one thread, the difference between renders at "
                      f"{ic['samples'][0]} and {ic['samples'][1]} samples.", "",
                      "| variant | instructions / sample | / classic (same system) | time ratio |", "|---|---|---|---|"]
            for v in r["variants"]:
                if "instructions_per_sample" in v:
                    lines.append(f"| {v['name']} | {v['instructions_per_sample']:.0f} | {num(v, 'instructions_ratio', 4)} | "
                                 f"{num(v, 'ratio_to_classic')} |")
            for name, c in ic["counts"].items():
                if "error" in c:
                    lines.append(f"| {name} | failed: {c['error']} | | |")
    ee = r.get("eevee_compile") or {}
    if ee:
        lines += ["", "## EEVEE shader compile (software GL: CPU work)", "",
                  "The first two 32x32 renders of each material (EEVEE compiles while it renders) "
                  f"minus the same for a plain emission material ({ee.get('plain_s', float('nan')):.2f} s), "
                  "one process, in this order, one measurement each (EEVEE may reuse code it "
                  "compiled for an earlier material).", "",
                  "| material | compile s | first use s |", "|---|---|---|"]
        if "error" in ee:
            lines.append(f"| (EEVEE failed: {ee['error']}) | | |")
        for name, x in ee.items():
            if isinstance(x, dict):
                lines.append(f"| {name} | {x['compile_s']:.2f} | {x['first_use_s']:.2f} |")
    if r["stress"]:
        k = r["stress_repeats"]
        lines += ["", f"## Sine cost inside OSL (stress: slope between {k[0]} and {k[1]} evaluations per shading point)", "",
                  "Wall time per evaluation with all render threads (one pass = one evaluation per "
                  "sample of every pixel).", "",
                  "| sine | s per pass | wall ns per eval | ratio to exact | paper's ratio (cycles) |",
                  "|---|---|---|---|---|"]
        for x in r["stress"]:
            pr = x.get("paper_ratio_to_exact")
            lines.append(f"| {x['sine']} | {x['seconds_per_extra_eval_pass']:.4f} | {x['wall_ns_per_eval']:.2f} | "
                         f"{x.get('ratio_to_exact', float('nan')):.2f} | {'' if pr is None else f'{pr:.2f}'} |")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":  # the counted process (COUNT_COMMAND)
    sys.exit(count_render(sys.argv[1]))
