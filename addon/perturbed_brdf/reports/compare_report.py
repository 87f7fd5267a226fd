"""The comparison report: metrics per variant, the Pareto front, the auto choice, and the
report files (HTML with the image grid, Markdown, JSON, the speed-against-error plot)."""
from __future__ import annotations

import html
import json
import math
import os
import platform
import statistics
from pathlib import Path

import numpy as np

from ..core import choice, imageio
from ..harness import decide, metrics, timing
from ..harness.scenes import Variant
from ..core.io_atomic import atomic_save_figure, atomic_write_text
from . import truth
from .machine import load_sentence, machine as _machine

AMPLIFY = 10.0  # difference heat maps show |variant - reference| x this, in display units
ERROR_KEY = "rmse"  # the error axis of the Pareto front and the plot




def _versions() -> dict:
    import numpy
    v = {"python": platform.python_version(), "numpy": numpy.__version__}
    try:
        import importlib.metadata as md
        for pkg in ("bpy", "OpenImageIO", "flip-evaluator", "matplotlib"):
            v[pkg] = md.version(pkg)
    except Exception:  # noqa: BLE001 - versions are informative
        pass
    return v


def _png(path: Path, display: np.ndarray) -> None:
    imageio.write_image(path, np.asarray(display, np.float32), fmt="png8")


def _heat(diff: np.ndarray) -> np.ndarray:
    import matplotlib
    cmap = matplotlib.colormaps["magma"]
    return cmap(np.clip(diff, 0, 1))[..., :3]


def _measurements(t: dict) -> dict[str, list[timing.Sweep]]:
    return {k: [timing.Sweep.from_json(m) for m in v.get("measurements", [])]
            for k, v in t.items() if not k.startswith("_")}


def timed_exponent(t: dict, exps: list[float]) -> float:
    """The exponent a scene's variants were timed at (the worker's record; the first one)."""
    return t.get("_timing", {}).get("exponent", exps[0])


def _timing_summary(specs, exps, variants, timed, load_before, strict) -> tuple[dict, dict]:
    """The run's timing facts (the primary clock, the load, pairs, what stayed undecided)
    and every scene's ratios to its reference, keyed by variant name (timed at one exponent)."""
    ratios = {}
    for spec in specs:
        ms = _measurements(timed[spec.name])
        e0 = timed_exponent(timed[spec.name], exps[spec.name])
        keys = {v["name"]: Variant(e0, v["name"]).key for v in variants}
        rs = timing.ratios({k: ms.get(k, []) for k in keys.values()}, keys["classic"])
        ratios[spec.name] = {name: rs[k] for name, k in keys.items()}
    per_scene = {s.name: dict(timed[s.name].get("_timing", {})) for s in specs}
    records = [r for info in per_scene.values() for r in info.get("load_per_round", [])]
    load = timing.busy(records + ([load_before] if load_before else []))
    return {"primary_clock": timing.primary_clock(list(ratios.values())), "primary_figure": "per_sample",
            "statistic": timing.STATISTIC, "order": timing.ORDER, "target_half_width": timing.TARGET_HALF_WIDTH,
            "load_before": load_before, "load": load,
            "withheld": bool(strict and load["busy"]), "per_scene": per_scene}, ratios


def _timing_fields(row: dict, rs: dict, clock: str, withheld: bool) -> None:
    """The row's ratios: every figure x clock, and the primary per-sample one on top."""
    if withheld:
        return
    row["timing"] = rs
    main = rs.get(f"per_sample_{clock}")
    if main:
        row["ratio_to_reference"] = main["ratio"]
        row["ratio_interval"] = [main["low"], main["high"]]
        row["ratio_half_width_rel"] = main["half_width_rel"]
    e2e = rs.get(f"end_to_end_{clock}")
    if e2e:
        row["end_to_end_ratio"] = e2e["ratio"]
        row["end_to_end_interval"] = [e2e["low"], e2e["high"]]


def build(out: Path, specs, exps, variants, quality, timed, *, budget: float, settings: dict,
          load_before: dict | None = None, strict: bool = False, instructions: dict | None = None,
          auto: bool = True) -> dict:
    """The report's data: per scene and exponent every row's error, time ratio, front and auto
    marks; ``instructions`` (scene -> variant name -> a result of ``harness.instructions.many_variants``, or
    None) adds the instruction count beside the time. ``auto``: mark the add-on's auto choice at
    each exponent (a scene file's materials have their own exponents: no such mark)."""
    img_dir = out / "images"
    img_dir.mkdir(exist_ok=True)
    summary, all_ratios = _timing_summary(specs, exps, variants, timed, load_before, strict)
    summary["sample_counts"] = timing.sample_counts(settings["samples"])
    clock, withheld = summary["primary_clock"], summary["withheld"]
    scenes_out = []
    for spec in specs:
        q, t = quality[spec.name], timed[spec.name]
        timing_of = {"ms": _measurements(t), "e0": timed_exponent(t, exps[spec.name]), "t": t,
                     "ratios": all_ratios[spec.name], "clock": clock, "withheld": withheld,
                     "counted": (instructions or {}).get(spec.name, {})}
        ex_out = []
        for e in exps[spec.name]:
            rows = [_row(v, q.get(Variant(e, v["name"]).key, {"status": "error", "error": "not rendered"}), timing_of,
                         out) for v in variants]
            stem = f"{spec.name}_n{e:g}"
            truth_info = _truth(q.get("_truth", {}).get(f"{e:g}"), rows, img_dir, stem, out)
            _errors_and_images(rows, img_dir, stem)
            view, neighbours = q.get("_footprint", {}), q.get("_neighbours")
            picks = _auto_picks(rows, e, budget, view, neighbours) if auto else {}
            ex_out.append({"exponent": e, "label": f"n = {e:g}", "reference": rows[0][0], "truth": truth_info,
                           "footprint": view or None, "neighbours": neighbours, "variants": [r for r, _ in rows[1:]],
                           **_marks(rows, picks, clock), **count_marks([r for r, _ in rows[1:]])})
        scenes_out.append({"name": spec.name, "title": spec.title, "notes": spec.notes, "exponents": ex_out})
    if instructions:
        from ..harness import instructions as counting
        rows = [r for by_row in instructions.values() for r in by_row.values() if "not_counted" not in r]
        summary["instructions"] = {"note": counting.NOTE, "size": counting.SIZE,
                                   "samples": [counting.LOW, counting.HIGH],
                                   "tool": counting.TOOL, "rows": len(rows),
                                   "cached": sum(1 for r in rows if r.get("cached"))}
    return {"scenes": scenes_out, "settings": settings, "timing": summary, "machine": _machine(),
            "versions": _versions(),
            "metrics": {"error_axis": ERROR_KEY, "rmse_psnr_max_abs": "linear RGB, PSNR peak 1",
                        "flip_mean": "LDR FLIP (flip-evaluator) of the sRGB display images",
                        "share_8bit_differs": "share of pixels whose 8-bit display value differs",
                        "heat_map_amplification": AMPLIFY, "budget": settings.get("budget")},
            }


def _row(v: dict, r: dict, tm: dict, out: Path) -> tuple[dict, str | None]:
    """One variant's row (status, times, ratio, instruction count) and its render's path; ``tm``:
    its scene's timing (timed at one exponent: the same shader's cost at every one)."""
    r = dict(r)
    tkey = Variant(tm["e0"], v["name"]).key
    tt, mm, clock = tm["t"].get(tkey, {}), tm["ms"].get(tkey, []), tm["clock"]
    row = {"name": v["name"], "method": v["method"], "sine_g": v["sine_g"], "sine_dg": v["sine_dg"],
           "role": v["role"], "status": r.get("status"), "error": r.get("error"),
           "times_s": [round(m.value("end_to_end", "wall"), 4) for m in mm],
           "measurements": [m.to_json() for m in mm], "timed_at_exponent": tm["e0"]}
    if tt.get("frames_s"):  # EEVEE: the first frame compiles the shaders
        row["frames_s"] = tt["frames_s"]
    if r.get("path"):  # the linear EXR every metric is computed from, relative to the report
        row["render"] = Path(os.path.relpath(r["path"], out)).as_posix()
    if tt.get("status") == "error" and row["status"] == "ok":
        row["status"], row["error"] = "error", tt.get("error")
    row["median_s"] = statistics.median(row["times_s"]) if row["times_s"] else None
    per = [m.value("per_sample", clock) for m in mm]
    row[f"per_sample_{clock}_median_s"] = statistics.median(per) if per else None
    if row["status"] == "ok" and mm:
        _timing_fields(row, tm["ratios"].get(v["name"], {}), clock, tm["withheld"])
    ic, ref_ic = tm["counted"].get(v["name"], {}), tm["counted"].get("classic", {})
    if "per_sample" in ic:
        row["instructions_per_sample"] = ic["per_sample"]
        row["instructions_counts"] = ic.get("counts")  # the LOW and HIGH render's totals
        if ref_ic.get("per_sample"):
            row["instructions_ratio"] = ic["per_sample"] / ref_ic["per_sample"]
    elif "error" in ic:
        row["instructions_error"] = ic["error"]
    elif "not_counted" in ic:
        row["instructions_not_counted"] = ic["not_counted"]
    return row, r.get("path")


def _errors_and_images(rows, img_dir: Path, stem: str) -> None:
    """Every row's error against the reference (the first row), its display image and its
    amplified difference image."""
    ref_row, ref_path = rows[0]
    ref = imageio.read_image(ref_path)[0][..., :3] if ref_row["status"] == "ok" and ref_path else None
    if ref is None:
        return
    _png(img_dir / f"{stem}_reference.png", metrics.to_display(ref))
    ref_row["image"] = f"images/{stem}_reference.png"
    for row, path in rows[1:]:
        if row["status"] != "ok" or not path:
            continue
        img = imageio.read_image(path)[0][..., :3]
        row.update(metrics.all_metrics(ref, img))
        safe = row["name"].replace("/", "_")
        _png(img_dir / f"{stem}_{safe}.png", metrics.to_display(img))
        d = np.abs(metrics.to_display(img) - metrics.to_display(ref)).max(-1) * AMPLIFY
        _png(img_dir / f"{stem}_{safe}_diff.png", _heat(d))
        row["image"], row["diff_image"] = f"images/{stem}_{safe}.png", f"images/{stem}_{safe}_diff.png"


def _auto_picks(rows, exponent: float, budget: float, view: dict, neighbours: dict | None = None) -> dict[str, str]:
    """Method -> the variant the add-on's auto choice builds at this exponent and footprint, for
    a map whose ``neighbours`` are these (``core.spread``)."""
    picks = {}
    for m in sorted({r["method"] for r, _ in rows if r["role"] == "variant"} - {"classic"}):
        # exact is rendered both ways; auto serves it the map that stores sin dg
        layout = choice.STORED_SIN_LAYOUT if m == "exact" else choice.LAYOUT_FOR.get(m)
        try:
            g, dg, _ = choice.choose_sines(m, layout, exponent, budget)
            f, _ = choice.choose_filtered(m, max_texels_per_pixel=view.get("max_texels_per_pixel"),
                                          neighbours=neighbours, exponent=exponent)
        except choice.ChoiceError:  # not a method the add-on builds (a failed variant)
            continue
        name = f"{m}/{dg if m == 'exact' else g}"
        if m == "exact" and dg == choice.MAP:
            name = "exact/map" + ("" if f == "none" else f" {f}")
        picks[m] = name
    return picks


def _marks(rows, picks: dict, clock: str) -> dict:
    """The Pareto front (by intervals), auto's marks and the cheapest 8-bit-identical variant
    with those tied with it: the block's fields (the rows get ``pareto`` and ``auto``)."""
    cand = [r for r, _ in rows if r["role"] == "variant" and r["status"] == "ok"
            and r.get("ratio_to_reference") is not None and ERROR_KEY in r]
    front = timing.pareto_front([(r["timing"][f"per_sample_{clock}"], r[ERROR_KEY]) for r in cand])
    for r, f in zip(cand, front):
        r["pareto"] = bool(f)
    for r, _ in rows:
        r["auto"] = r["name"] in picks.values()
    identical = [r for r in cand if r["share_8bit_differs"] == 0.0]
    cheapest, rule = None, None
    if identical:  # by intervals (harness.decide): a tie to the fewest instructions, else the plan's order
        by = {r["name"]: r for r in identical}
        counted = {n: r.get("instructions_per_sample") for n, r in by.items()}
        name, rule = decide.cheapest(list(by), {n: r["timing"][f"per_sample_{clock}"] for n, r in by.items()},
                                     instructions=counted if all(counted.values()) else None)
        cheapest = by[name]
    # variants as cheap as the cheapest within their intervals: not counted as slower
    tied = [r["name"] for r in identical if r is not cheapest and not timing.faster(
        cheapest["timing"][f"per_sample_{clock}"], r["timing"][f"per_sample_{clock}"])] if cheapest else []
    return {"auto": picks, "cheapest_identical": cheapest["name"] if cheapest else None,
            "cheapest_identical_tied": tied, "cheapest_identical_rule": rule,
            "auto_on_front": {m: any(r.get("pareto") for r in cand if r["name"] == n) for m, n in picks.items()}}


#: Two counts closer than this (relative) are the same cost: the count per pixel sample moves by
#: up to 0.35 % between 32 and 64 px renders (the pixels differ), four counts of one render by 1e-5.
COUNT_RESOLUTION = 1e-3


def count_marks(rows: list[dict]) -> dict:
    """What the instruction counts say of a block's rows (deterministic, where the clock's
    intervals overlap): the rows cheaper than classic by count, the rows on the front by count
    and error (``pareto_count`` on the rows), and the rows whose clock interval lies wholly on
    the other side of 1 from their count ratio (the two axes disagree beyond the clock's doubt)."""
    cand = [r for r in rows if r.get("status") == "ok" and r.get("instructions_ratio") is not None
            and r.get(ERROR_KEY) is not None and r.get("role") == "variant"]

    def dominates(a, b):
        cheaper = a["instructions_ratio"] < b["instructions_ratio"] * (1 - COUNT_RESOLUTION)
        as_cheap = a["instructions_ratio"] <= b["instructions_ratio"] * (1 + COUNT_RESOLUTION)
        return as_cheap and a[ERROR_KEY] <= b[ERROR_KEY] and (cheaper or a[ERROR_KEY] < b[ERROR_KEY])
    for r in cand:
        r["pareto_count"] = not any(dominates(o, r) for o in cand if o is not r)
    disagree = []
    for r in cand:
        c, iv = r["instructions_ratio"], r.get("ratio_interval")
        if iv and ((c < 1 - COUNT_RESOLUTION and iv[0] > 1) or (c > 1 + COUNT_RESOLUTION and iv[1] < 1)):
            disagree.append(r["name"])
    return {"cheaper_by_count": [r["name"] for r in cand if r["instructions_ratio"] < 1 - COUNT_RESOLUTION],
            "front_by_count": [r["name"] for r in cand if r["pareto_count"]], "clock_disagrees": disagree}


def count_lines(x: dict) -> list[str]:
    """The block's verdict by instruction count, beside the clock's."""
    by = {v["name"]: v for v in x["variants"]}
    if not any("instructions_ratio" in v for v in by.values()):
        return []

    def named(n):
        return f"`{n}` ({by[n]['instructions_ratio']:.3f})"
    cheaper = ", ".join(named(n) for n in x.get("cheaper_by_count", [])) or "none"
    front = ", ".join(f"`{n}`" for n in x.get("front_by_count", [])) or "none"
    dis = x.get("clock_disagrees", [])
    clock = ("; the clock's interval says otherwise for "
             + ", ".join(f"`{n}` (count {by[n]['instructions_ratio']:.3f}, clock {ratio_cell(by[n])})" for n in dis)
             if dis else "; no row's clock interval says otherwise")
    return ["", f"By instruction count (deterministic; it decides where the clock's intervals overlap): cheaper "
                f"than classic: {cheaper}; on the front by count and error: {front}{clock}."]


def _truth(entry: dict | None, rows, img_dir: Path, stem: str, out: Path) -> dict | None:
    """Every row's error against the truth (``row["vs_truth"]``) and the truth's record: its
    samples, seeds, noise and whether it meets ``truth.CRITERION``; None without a truth."""
    if not entry:
        return None
    if "error" in entry:
        return {"error": entry["error"]}
    img, noise, seed_psnr = truth.load(entry)
    _png(img_dir / f"{stem}_truth.png", metrics.to_display(img))
    for row, path in rows:
        if row["status"] == "ok" and path:
            row["vs_truth"] = truth.against(img, imageio.read_image(path)[0][..., :3])
    info = truth.assess(noise, [r.get("vs_truth", {}).get("rmse") for r, _ in rows])
    info.update(samples=entry["samples"], seeds=entry["seeds"], rounds=entry.get("rounds", [entry["samples"]]),
                cached=entry.get("cached", False), rendered_rounds=entry.get("rendered_rounds"),
                margins_by_round=[[n, m] for n, m in entry.get("history", [])],
                engine=entry["engine"], shading=entry["shading"],
                seed_psnr_db=seed_psnr, image=f"images/{stem}_truth.png",
                renders=[Path(os.path.relpath(p, out)).as_posix() for p in entry["paths"]])
    return info


def _label(x: dict) -> str:
    """A block's title: ``n = 200``, or what a scene file's block says of its exponents."""
    return x.get("label") or f"n = {x['exponent']:g}"


def _n(x: dict) -> str:
    return "own" if x["exponent"] is None else f"{x['exponent']:g}"


def _fmt(x, spec=".3g"):
    if x is None:
        return "—"
    return format(x, spec)


def front_cell(v: dict) -> str:
    """``yes`` on the front by the clock's intervals, ``count`` on the front by instruction count."""
    return ", ".join(w for w, on in (("yes", v.get("pareto")), ("count", v.get("pareto_count"))) if on)


def ratio_cell(v: dict, key: str = "ratio") -> str:
    """A ratio with its 95 % interval: ``0.83 [0.80, 0.86]``."""
    if key == "ratio":
        r, iv = v.get("ratio_to_reference"), v.get("ratio_interval")
    else:
        r, iv = v.get("end_to_end_ratio"), v.get("end_to_end_interval")
    if r is None:
        return "—"
    return f"{r:.2f} [{iv[0]:.2f}, {iv[1]:.2f}]" if iv else f"{r:.2f}"


def load_line(r: dict) -> str:
    """The report's first line about the machine: quiet or busy while timing, and how much."""
    t = r.get("timing", {})
    if r.get("settings", {}).get("timed") is False:
        return "Not timed (--no-timing): errors only."
    return load_sentence(t.get("load", {}), t.get("withheld", False))


def timing_lines(r: dict) -> list[str]:
    """How to read the time columns, and what the pairs reached."""
    t = r.get("timing", {})
    if not t:
        return []
    if r.get("settings", {}).get("timed") is False:
        return ["The time columns are empty (--no-timing)."]
    per = t.get("per_scene", {})
    left = {s: info.get("undecided", []) for s, info in per.items()}
    pairs = ", ".join(f"{s}: {min(info.get('pairs', {0: 0}).values(), default=0)} to "
                      f"{max(info.get('pairs', {0: 0}).values(), default=0)} pairs a variant "
                      f"({info.get('stopped', '')}, {info.get('seconds', 0):.0f} s)" for s, info in per.items())
    counts = ", ".join(str(k) for k in t.get("sample_counts") or [])
    lines = [f"Time columns: **per-sample cost** (the slope of a line fitted through renders at {counts} samples: "
             f"the shading work without each render's fixed cost) on the **{t['primary_clock']}** clock "
             f"(the steadier of wall and process-CPU time in this run), as a ratio to classic with its 95 % "
             f"interval `ratio [low, high]` ({t['statistic']}); `end to end` is the whole render at the "
             f"scene's samples. Order: {t.get('order', '')}; after two pairs each, further pairs go to the "
             "variants whose place on the front or in the cheapest list is still open (racing). Each variant is "
             "timed at the scene's first exponent (the exponent is a shader parameter; it does not change the "
             "instructions executed). results.json has every figure on both clocks.",
             "", f"Pairs per scene: {pairs}."]
    hard = {s: info for s, info in per.items() if info.get("hard_budget")}
    if hard:  # --quick in EEVEE: the budget is a hard limit, so it says what it could resolve
        lines.append("With --quick in EEVEE the timed budget is a hard limit (frames cost seconds there): "
                     + "; ".join(f"{s}: {info.get('budget_s') or 0:.1f} s left for pairs after the first frames, "
                                 f"{sum(1 for n in info.get('pairs', {}).values() if n)} of "
                                 f"{len(info.get('pairs', {}))} variants timed, "
                                 f"{sum(1 for n in info.get('pairs', {}).values() if n >= 2)} with two pairs or more"
                                 for s, info in hard.items())
                     + ". Without --quick the full protocol runs.")
    n_left = sum(len(v) for v in left.values())
    if n_left:
        lines.append(f"Still open, with intervals wider than ±{100 * t['target_half_width']:.0f} %, when the time "
                     "budget ran out: " + "; ".join(f"{s}: {', '.join(v)}" for s, v in left.items() if v) + ".")
    else:
        lines.append(f"Every open place was settled (or its interval reached ±{100 * t['target_half_width']:.0f} %).")
    return lines


def headline(report: dict) -> str:
    """The README's headline table: per scene x exponent, the reference, the paper's isotropic
    method with its best sine, exact, and the cheapest 8-bit-identical variant; both speed axes,
    the clock and (where counted) the instructions per sample."""
    counted = any("instructions_ratio" in v for s in report["scenes"] for x in s["exponents"] for v in x["variants"])
    lines = ["| scene | n | variant | time / classic (per sample) | "
             + ("instructions / classic | " if counted else "") + "RMSE | PSNR dB | mean FLIP | 8-bit px differ |",
             "|---|---|---|---|" + ("---|" if counted else "") + "---|---|---|---|"]
    for s in report["scenes"]:
        for x in s["exponents"]:
            by = {v["name"]: v for v in x["variants"]}
            pick = []
            iso = [v for v in x["variants"] if v["method"] == "isotropic" and v["status"] == "ok" and "rmse" in v]
            if iso:
                pick.append(min(iso, key=lambda v: v["rmse"])["name"])
            for n in ("exact/map", x.get("cheapest_identical"), "native"):
                if n and n in by and n not in pick:
                    pick.append(n)
            for n in pick:
                v = by[n]
                tag = " (cheapest identical)" if n == x.get("cheapest_identical") else ""
                ic = f"{_fmt(v.get('instructions_ratio'), '.3f')} | " if counted else ""
                lines.append(f"| {s['name']} | {_n(x)} | {n}{tag} | {ratio_cell(v)} | {ic}"
                             f"{_fmt(v.get('rmse'))} | {_fmt(v.get('psnr_db'), '.1f')} | {_fmt(v.get('flip_mean'))} | "
                             f"{_fmt(v.get('share_8bit_differs'), '.1%') if v.get('share_8bit_differs') is not None else '—'} |")
    return "\n".join(lines)


def engine_line(st: dict) -> str:
    """What rendered the rows: the engine, the backend and how the maps were read."""
    if st.get("engine") == "eevee":
        if "eevee" in st:  # a scene file: its own settings, as saved
            how = f"the file's own EEVEE settings ({settings_list(st['eevee'])})"
        else:
            how = (f"EEVEE's shadows {'on' if st.get('eevee_shadows') else 'off'} (on only where the scene can "
                   "cast one), ray tracing off, packed maps mip-mapped by EEVEE")
        return (f"EEVEE, node materials (the auto backend's choice there), {how}; under software GL (llvmpipe) "
                "frame times are a CPU's, not a GPU's")
    maps = (", file maps (OpenImageIO's texture system mip-maps them by ray differentials)"
            if st.get("maps") == "file" else ", packed maps (read texel by texel, no mip-maps)")
    if st.get("engine") == "svm":
        return (f"Cycles SVM ({st.get('device', 'CPU')}), node materials shadowed by Cycles' own lamps: the shader "
                "program of every GPU (CUDA, HIP, Metal, OptiX); maps read by Image Texture nodes, Linear "
                "(bilinear between texels, as an artist's node material reads them); the truth in Cycles OSL on "
                "the CPU")
    return f"Cycles OSL (CPU){maps}"


def settings_list(settings: dict) -> str:
    """``{"shadows": True, "shadow rays": 1}`` as "shadows on, shadow rays 1"."""
    return ", ".join(f"{k} {('on' if v else 'off') if isinstance(v, bool) else v}" for k, v in settings.items())


def _durations(d: dict) -> str:
    """``{"quality_s": 39.9, ...}`` as "quality 39.9 s, ..." (the phases in the order run)."""
    return ", ".join(f"{k.removesuffix('_s').replace('_', ' ')} {v:g} s" for k, v in d.items()) or "not recorded"


def to_markdown(r: dict, intro: list[str] = (), sections: list[str] = ()) -> str:
    """The Markdown report; ``intro`` lines after the load line, ``sections`` at the end."""
    st = r["settings"]
    lines = ["# Speed against error: angle-perturbed BRDF vs classic normal mapping", "",
             load_line(r), "", *intro,
             f"{r['machine']['cpu']}, {st['threads']} threads for timed renders; {st['resolution'][0]}x{st['resolution'][1]} px, "
             f"{st['samples']} spp, {engine_line(st)}; bracketed pairs. "
             f"Durations: {_durations(r.get('durations', {}))}.", "", *timing_lines(r), "",
             f"Errors against the classic normal-mapping render "
             f"{ {'eevee': 'in EEVEE ', 'svm': 'in Cycles SVM '}.get(st.get('engine'), '')}"
             "(same lamp, camera and samples): RMSE, PSNR (peak 1) "
             "and max abs on linear RGB; mean FLIP and the share of pixels whose 8-bit value differs on the "
             "display image. `native` is Blender's Principled BSDF + Normal Map node with the real lamp "
             "(context only: a different BRDF).", "", "## Headline", "", headline(r), ""]
    ic = r.get("timing", {}).get("instructions")
    counted = bool(ic)
    if ic:
        n, cached = ic.get("rows", 0), ic.get("cached", 0)
        made = ("counted in this run" if not cached else f"all {n} rows from the cache" if cached == n
                else f"{cached} of {n} rows from the cache, the others counted in this run")
        lines += [f"`instructions / classic`: instructions executed per pixel sample over classic's, counted with "
                  f"Valgrind's callgrind ({ic['size']}x{ic['size']} px, one thread, renders at {ic['samples'][0]} and "
                  f"{ic['samples'][1]} samples, one process a scene; the count in brackets; {made}). {ic['note']} "
                  "`front`: on the speed/error front by the clock's intervals (yes) and by the count (count)."
                  + "".join(sorted({f" `{v['name']}` has no count: it {v['instructions_not_counted']}."
                                    for s in r["scenes"] for x in s["exponents"] for v in x["variants"]
                                    if "instructions_not_counted" in v})), ""]
    for s in r["scenes"]:
        for x in s["exponents"]:
            frames = any(v.get("frames_s") for v in [x["reference"], *x["variants"]])
            lines += [f"## {s['title']} — {_label(x)}", "",
                      f"Reference time {_fmt(x['reference'].get('median_s'), '.3f')} s. "
                      + ("Auto picks: " + ", ".join(f"{m} → `{n}` ({'on' if x['auto_on_front'].get(m) else 'off'} "
                                                    "the front)" for m, n in sorted(x["auto"].items())) + ". "
                         if x["auto"] else "") + "Cheapest 8-bit-identical: "
                      + (f"`{x['cheapest_identical']}`" if x["cheapest_identical"] else "**none of the angle methods**")
                      + (f" (as cheap within the intervals: {', '.join(x['cheapest_identical_tied'])})"
                         if x.get("cheapest_identical_tied") else "") + ".",
                      *truth_lines(x), *count_lines(x),
                      "", "| variant | status | time / classic (per sample) | end to end | "
                      + ("instructions / classic | " if counted else "")
                      + "RMSE | PSNR dB | max abs | mean FLIP | 8-bit differ | "
                      + ("RMSE vs truth | PSNR vs truth | " if x.get("truth") else "")
                      + ("first / next frame s | " if frames else "") + "front | auto |",
                      "|---|---|---|---|" + ("---|" if counted else "") + "---|---|---|---|---|"
                      + ("---|---|" if x.get("truth") else "") + ("---|" if frames else "") + "---|---|"]
            for v in [x["reference"]] * bool(x.get("truth")) + x["variants"]:
                ic = ""
                if counted:
                    ic = (f"{_fmt(v.get('instructions_ratio'), '.4f')} ({v['instructions_per_sample']:.0f}) | "
                          if "instructions_per_sample" in v else f"{v.get('instructions_error', '—')} | ")
                lines.append(f"| {v['name']} | {v['status']} | {ratio_cell(v)} | {ratio_cell(v, 'end_to_end')} | {ic}{_fmt(v.get('rmse'))} | "
                             f"{_fmt(v.get('psnr_db'), '.1f')} | {_fmt(v.get('max_abs'))} | {_fmt(v.get('flip_mean'))} | "
                             f"{_fmt(v.get('share_8bit_differs'), '.2%') if v.get('share_8bit_differs') is not None else '—'} | "
                             + (f"{_fmt(v.get('vs_truth', {}).get('rmse'))} | "
                                f"{_fmt(v.get('vs_truth', {}).get('psnr_db'), '.1f')} | " if x.get("truth") else "")
                             + (f"{' / '.join(f'{t:.2f}' for t in v.get('frames_s') or ()) or '—'} | " if frames else "")
                             + f"{front_cell(v)} | {'yes' if v.get('auto') else ''} |")
            lines.append("")
    return "\n".join([*lines, *sections])


def truth_lines(x: dict) -> list[str]:
    """What a block says of its truth: how it was rendered and whether it meets the criterion."""
    t = x.get("truth")
    if not t:
        return []
    if "error" in t:
        return ["", f"The truth could not be rendered: {t['error']}."]
    if t["margin"] is None:
        return ["", f"Truth: {t['samples']} samples; no row rendered to compare with it."]
    verdict = ("meets" if t["converged"] else "**does not meet**")
    rounds = ", ".join(map(str, t["rounds"]))
    made = ("from the cache" if not t.get("rendered_rounds") else
            f"{t['rendered_rounds']} round(s) added to the cached truth" if t["cached"] else "rendered in this run")
    return ["", f"Truth: {t['shading']}, Cycles, {t['samples']} samples (rounds of {rounds} samples; {made}), "
                f"seeds {', '.join(map(str, t['seeds']))}; "
                f"the two seeds agree to {t['seed_psnr_db']:.1f} dB, its noise RMSE {t['noise_rmse']:.3g} is "
                f"1/{t['margin']:.3g} of the smallest row's RMSE against it ({t['smallest_row_rmse']:.3g}): it "
                f"{verdict} the criterion ({t['criterion']}). The first row is the reference itself against "
                "the truth."]


def plot(r: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    exps = sorted({x["exponent"] for s in r["scenes"] for x in s["exponents"]}, key=lambda e: (e is None, e))
    # the second row: the same rows' RMSE against the truth, where there is one
    kinds = [("RMSE against classic normal mapping (linear)", lambda v: v.get(ERROR_KEY))]
    if any(x.get("truth") for s in r["scenes"] for x in s["exponents"]):
        kinds.append(("RMSE against the truth (linear)", lambda v: v.get("vs_truth", {}).get("rmse")))
    fig, axes = plt.subplots(len(kinds), max(1, len(exps)), figsize=(5.2 * max(1, len(exps)), 4.2 * len(kinds)),
                             squeeze=False)
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]  # any number of scenes
    colors = {s["name"]: cycle[i % len(cycle)] for i, s in enumerate(r["scenes"])}
    for (xlabel, err), row_axes in zip(kinds, axes):
        for ax, e in zip(row_axes, exps):
            _plot_block(ax, r, e, err, colors, xlabel)
    fig.tight_layout()
    atomic_save_figure(fig, path)
    plt.close(fig)


def _plot_block(ax, r: dict, e, err, colors: dict, xlabel: str) -> None:
    """One panel: every scene's variants at exponent ``e``, time against ``err(row)``."""
    for s in r["scenes"]:
        for x in s["exponents"]:
            if x["exponent"] != e:
                continue
            pts = [v for v in x["variants"] if v.get("ratio_to_reference") and err(v) is not None
                   and v["role"] == "variant"]
            if not pts:
                continue
            xs = [max(err(v), 1e-7) for v in pts]
            ys = [v["ratio_to_reference"] for v in pts]
            lo = [y - (v.get("ratio_interval") or [y, y])[0] for y, v in zip(ys, pts)]
            hi = [(v.get("ratio_interval") or [y, y])[1] - y for y, v in zip(ys, pts)]
            ax.errorbar(xs, ys, yerr=[lo, hi], fmt="o", ms=3.5, color=colors[s["name"]], alpha=0.7,
                        elinewidth=0.8, capsize=1.5, label=s["name"])
            front = sorted([(max(err(v), 1e-7), v["ratio_to_reference"], v["name"]) for v in pts if v.get("pareto")])
            if front:
                ax.plot([f[0] for f in front], [f[1] for f in front], "-o", color=colors[s["name"]], ms=5, mfc="none")
            for fx, fy, name in front:  # which variant each point of the front is
                ax.annotate(name, (fx, fy), xytext=(3, 3), textcoords="offset points", fontsize=6,
                            color=colors[s["name"]])
    ax.axhline(1.0, color="grey", lw=0.8, ls="--")
    ax.annotate("classic: time 1, no error against itself", (0.99, 1.0), xycoords=("axes fraction", "data"),
                xytext=(0, -8), textcoords="offset points", fontsize=6, color="grey", ha="right")
    ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("per-sample time / classic (95 % interval)")
    label = next(_label(x) for s in r["scenes"] for x in s["exponents"] if x["exponent"] == e)
    ax.set_title(f"{label}\n(line and open circles: Pareto front against classic, named)", fontsize=10)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)


def to_html(r: dict, intro: str = "", sections: str = "") -> str:
    """The HTML report; ``intro`` and ``sections`` (HTML) after the load line and at the end."""
    e = html.escape
    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>perturbed_brdf: speed against error</title>",
             "<style>body{font-family:sans-serif;margin:1.5em;max-width:1400px}table{border-collapse:collapse;font-size:13px}"
             "td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}td:first-child{text-align:left}"
             ".grid{display:grid;grid-template-columns:repeat(3,auto);gap:6px;align-items:start}"
             ".grid img{width:100%;max-width:400px;image-rendering:pixelated}.cap{font-size:12px}</style></head><body>",
             "<h1>Angle-perturbed BRDF against classic normal mapping</h1>",
             f"<div id='load'>{md_html(load_line(r))}</div>",
             "<h2>Speed against error</h2>" + (
                 f"<p>The plot could not be drawn: {e(r['plot_error'])}</p>" if r.get("plot_error") else
                 "<img id='plot' src='speed_vs_error.png' alt='speed against error' style='max-width:100%'>"),
             "<h2>Headline</h2>", md_html(headline(r)), intro]
    measured = ["<h2>How this was measured</h2>",
                md_html(f"{r['machine']['cpu']}; {r['settings']['resolution'][0]}x{r['settings']['resolution'][1]} px, "
                        f"{r['settings']['samples']} spp; {r['settings']['threads']} threads, bracketed pairs. "
                        f"Difference heat maps: |variant − reference| × {AMPLIFY:g} in display units."),
                md_html("\n".join(timing_lines(r)))]
    for s in r["scenes"]:
        for x in s["exponents"]:
            parts.append(f"<h2>{e(s['title'])} — {e(_label(x))}</h2>")
            cheap = x["cheapest_identical"]
            parts.append("<p>" + ("Auto: " + ", ".join(f"{e(m)} → <code>{e(n)}</code>"
                                                        for m, n in sorted(x["auto"].items())) + ". "
                                  if x["auto"] else "") + "Cheapest 8-bit-identical: " + (f"<code>{e(cheap)}</code>" if cheap else
                                                           "<b>none of the angle methods</b>") + ".</p>")
            parts.append(f"<div class='truth'>{md_html(chr(10).join(truth_lines(x)))}</div>")
            show = [v for v in x["variants"] if v.get("image") and (v.get("pareto") or v.get("auto") or v["name"] in ("native",))]
            parts.append("<div class='grid'>")
            t = x.get("truth") or {}
            if t.get("image"):
                parts.append(f"<div><img src='{e(t['image'])}' alt='truth'><div class='cap'>truth ({t['samples']} "
                             f"samples, Cycles)</div></div><div></div><div></div>")
            for v in show:
                ref = x["reference"].get("image", "")
                parts.append(f"<div><img src='{e(ref)}' alt='reference'><div class='cap'>classic (reference)</div></div>"
                             f"<div><img src='{e(v['image'])}' alt='{e(v['name'])}'><div class='cap'>{e(v['name'])}"
                             f" — PSNR {_fmt(v.get('psnr_db'), '.1f')} dB, time ×{e(ratio_cell(v))}</div></div>"
                             f"<div><img src='{e(v.get('diff_image', ''))}' alt='difference'><div class='cap'>difference ×{AMPLIFY:g}</div></div>")
            parts.append("</div><details><summary>all variants</summary><table><tr><th>variant</th><th>status</th>"
                         "<th>time/classic</th><th>RMSE</th><th>PSNR</th><th>max abs</th><th>FLIP</th><th>8-bit differ</th>"
                         + ("<th>RMSE vs truth</th><th>PSNR vs truth</th>" if t else "") + "<th>front</th><th>auto</th></tr>")
            for v in [x["reference"]] * bool(t) + x["variants"]:
                vt = v.get("vs_truth", {})
                parts.append(f"<tr><td>{e(v['name'])}</td><td>{e(str(v['status']))}</td><td>{e(ratio_cell(v))}</td>"
                             f"<td>{_fmt(v.get('rmse'))}</td><td>{_fmt(v.get('psnr_db'), '.1f')}</td><td>{_fmt(v.get('max_abs'))}</td>"
                             f"<td>{_fmt(v.get('flip_mean'))}</td><td>{_fmt(v.get('share_8bit_differs'), '.2%') if v.get('share_8bit_differs') is not None else '—'}</td>"
                             + (f"<td>{_fmt(vt.get('rmse'))}</td><td>{_fmt(vt.get('psnr_db'), '.1f')}</td>" if t else "")
                             + f"<td>{'yes' if v.get('pareto') else ''}</td><td>{'yes' if v.get('auto') else ''}</td></tr>")
            parts.append("</table></details>")
    parts.append(sections)
    parts += measured
    parts.append("<script>document.addEventListener('DOMContentLoaded',function(){var im=document.images,ok=0,n=im.length,"
                 "c=function(){ok=0;for(var i=0;i<n;i++){if(im[i].complete&&im[i].naturalWidth>0)ok++;}"
                 "document.body.setAttribute('data-images',ok+'/'+n);};for(var i=0;i<n;i++){im[i].addEventListener('load',c);"
                 "im[i].addEventListener('error',c);}c();});</script>")
    parts.append("</body></html>")
    return "\n".join(parts)


def md_html(text: str) -> str:
    """Markdown (the report's paragraphs and tables) as HTML, by Python-Markdown."""
    import markdown
    return markdown.markdown(text, extensions=["tables"])


def _clean(o):
    if isinstance(o, float) and (math.isnan(o) or math.isinf(o)):
        return None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_clean(v) for v in o]
    return o


def write(out: Path, r: dict, markdown=to_markdown, page=to_html) -> None:
    """Every report file; a plot that fails is named in the report, and nothing else is lost.
    ``markdown`` and ``page``: the report's own Markdown and HTML writers."""
    try:
        plot(r, out / "speed_vs_error.png")
    except Exception as ex:  # noqa: BLE001 - the renders and tables must survive a plotting bug
        r["plot_error"] = f"{type(ex).__name__}: {ex}"
    atomic_write_text(out / "results.json", json.dumps(_clean(r), indent=1))
    atomic_write_text(out / "report.md", markdown(r))
    atomic_write_text(out / "report.html", page(r))
