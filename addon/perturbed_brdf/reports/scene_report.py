"""The scene-file report: the comparison report of ``compare_report`` for a user's scene file,
with what was converted and what was left, every material's own error, the lamps the material
models only approximately, and the tuned scene's result."""
from __future__ import annotations

import html
from pathlib import Path

from ..core import imageio
from ..harness import attribution, metrics
from ..harness.scenes import Variant
from . import compare_report as cr

#: A scene file's one block of variants: its key exponent (the materials have their own).
EXPONENT = 0.0
LABEL = "each material's own exponent (from its roughness)"


def _image(path):
    return imageio.read_image(path)[0][..., :3]


def _path(quality: dict, name: str, kind: str = "path") -> str | None:
    """A row's linear render (``kind="path"``) or its image as the file shows it ("display")."""
    return quality.get(Variant(EXPONENT, name).key, {}).get(kind)


def _shown(path: str | None):
    """A display image's levels (``attribution.read_levels``), or None where there is none."""
    return attribution.read_levels(Path(path)) if path else None


def _pair(ref, img):
    """``per_material``'s ``display``: both images' levels, or None where either is missing."""
    return (ref, img) if ref is not None and img is not None else None


def add_scene(report: dict, record: dict, scene_file: dict, quality: dict) -> None:
    """Add to ``report`` (one scene, one block) the file's facts and every variant's error on
    every converted material's pixels (``harness.attribution``) against classic."""
    s = report["scenes"][0]
    x = s["exponents"][0]
    x["exponent"], x["label"] = None, LABEL
    ids = attribution.read_ids(Path(record["material_ids"]))
    names = {int(k): n for k, n in record["material_names"].items()}
    converted = set(record["converted"])
    ref_path = _path(quality, x["reference"]["name"])
    rows = {}
    if ref_path:
        ref = _image(ref_path)
        ref_shown = _shown(_path(quality, x["reference"]["name"], "display"))  # read once, not once a row
        for v in x["variants"]:
            p = _path(quality, v["name"])
            if v["status"] == "ok" and p:
                rows[v["name"]] = attribution.per_material(
                    ref, _image(p), ids, names, converted,
                    display=_pair(ref_shown, _shown(_path(quality, v["name"], "display"))))
    inner = attribution.interior(ids)  # once, not once a material
    counts = {n: int((inner == k).sum()) for k, n in names.items()}
    report["scene_file"] = dict(scene_file, converted=record["converted"], left=record["left"],
                                prepared=record["prepared"], lamps=record["lamps"],
                                material_pixels=counts, failed=record.get("failed", {}),
                                material_ids=record["material_ids"], material_names=record["material_names"])
    report["per_material"] = rows


def add_tuned(report: dict, choice: dict, result: dict, quality: dict, out: Path) -> None:
    """Add the tuned scene: each material's choice and the tuned render against classic and
    native (the whole image and every converted material's pixels)."""
    st = report["settings"]
    t = {"budget": st["budget"], "budget_space": st["budget_space"], "choice": choice, "status": result.get("status")}
    if result.get("status") != "ok":
        t["error"] = result.get("error")
        report["tuned"] = t
        return
    rec = report["scene_file"]
    tuned = _image(result["path"])
    tuned_shown = _shown(result.get("display"))
    ids = attribution.read_ids(Path(rec["material_ids"]))
    names = {int(k): n for k, n in rec["material_names"].items()}
    for against in ("classic", "native"):
        p = _path(quality, against)
        if not p:
            continue
        ref = _image(p)
        shown = _pair(_shown(_path(quality, against, "display")), tuned_shown)
        t[f"against_{against}"] = dict(metrics.all_metrics(ref, tuned),
                                       per_material=attribution.per_material(ref, tuned, ids, names,
                                                                             set(rec["converted"]), display=shown))
    t["tuned_file"], t["image"] = result["tuned_file"], "images/tuned.png"
    cr._png(out / "images" / "tuned.png", metrics.to_display(tuned))
    report["tuned"] = t


def _db(x) -> str:
    return "identical" if x is None else f"{x:.1f}"


#: What each budget space measures, in the report's words (``harness.tune``).
SPACE_WORDS = {"display": "the image as the file shows it: its view transform and look applied by Blender, "
                          "clipped, in 8-bit levels; a variant is within the budget on a material when 99 % of its "
                          "pixels are at most that many levels off classic",
               "linear": "the render's scene-linear values, PSNR with peak 1; a highlight far above 1 weighs "
                         "what the display clips"}


def _levels(x: dict) -> str:
    d = x.get("display")
    return f"{d['levels_p99']} / {d['share_over_1_level']:.1%}" if d else "— / —"


def _view_line(r: dict) -> str:
    v = r["scene_file"]["prepared"].get("view")
    if not v:
        return "The display errors are not measured (no display images)."
    look = "" if v["look"] in ("None", "") else f", look {v['look']}"
    return (f"Display errors are of the image as the file shows it: {v['display_device']}, view "
            f"{v['view_transform']}{look}, exposure {v['exposure']:g}, gamma {v['gamma']:g}"
            + (", with curves" if v.get("curves") else "") + ", 8-bit.")


def intro_lines(r: dict) -> list[str]:
    f = r["scene_file"]
    p = f["prepared"]
    eevee, svm = p.get("rendered_in") == "eevee", p.get("rendered_in") == "svm"
    engine = f"; the file's engine is {p['engine']}" if p.get("engine", "CYCLES") != "CYCLES" and not eevee else ""
    how = ("EEVEE with the file's own settings: " + cr.settings_list(p["eevee"]) if eevee
           else "Cycles SVM on the CPU (the shader program of every GPU), every row" + engine if svm
           else f"Cycles {p['shading_system']}" + engine)
    twins = "the node backend's" if eevee or svm else "OSL"
    tres = r.get("timing", {}).get("per_scene", {}).get("file", {}).get("resolution")
    timed = (f" Timed renders show the same view at {tres[0]}x{tres[1]} px (the same mix of materials at a "
             "fraction of the cost); native is context and is not timed." if tres else "")
    lines = [f"Scene file **{f['name']}** (sha256 `{f['sha256']}`), camera `{p['camera']}`, frame {p['frame']}, "
             f"view layer `{p['view_layer']}`, {p['resolution'][0]}x{p['resolution'][1]} px, {p['samples']} spp, "
             "the file's lamps, world" + (" and pixel filter" if eevee else f", pixel filter and {p['bounces']} bounces")
             + ". `native` is the file as it came "
             f"({how}); `classic` (the reference) and every variant are the converted materials ({twins}), "
             "all at once; unconverted materials render as they are in every row." + timed,
             "", "The converted materials take direct light from the wired lamps and a constant ambient term "
             "(the world's colour when it is plain); they do not reflect the world or other objects, so a metal "
             "shows its lamp highlights only, where native shows its reflections.", ""]
    lines += ["## Materials", "", "| material | converted | pixels (interior) | |", "|---|---|---|---|"]
    for n in f["converted"]:
        lines.append(f"| {n} | yes | {f['material_pixels'].get(n, 0)} | |")
    for n, why in f["left"].items():
        lines.append(f"| {n} | no | {f['material_pixels'].get(n, 0)} | left as it is: {why} |")
    lines += ["", "A material's pixels are those that show it, with their eight neighbours, at the pixel "
              "centres (a flat-colour render); edge pixels mix materials and count in the whole image only.", ""]
    lines += ["## Lamps: where the comparison with native is not like for like", ""]
    for lamp in f["lamps"]:
        notes = "; ".join(lamp["approximations"]) or "modelled as Blender does"
        lines.append(f"- **{lamp['name']}** ({lamp['type']}; shadows: {lamp['shadows'] or '—'}): {notes}.")
    if not f["lamps"]:
        lines.append("- The scene has no lamp: the converted materials show their ambient term only.")
    return [*lines, ""]


def section_lines(r: dict) -> list[str]:
    pm = r.get("per_material", {})
    mats = sorted({m for rows in pm.values() for m in rows})
    lines = ["## Error per material (against classic, on each material's pixels)", ""]
    if not mats:
        return [*lines, "No converted material shows in the image.", ""]
    lines += [_view_line(r), "",
              "| variant | " + " | ".join(f"{m}: PSNR dB / max / p99 levels / >1 level" for m in mats) + " |",
              "|---|" + "---|" * len(mats)]
    for v, rows in pm.items():
        cells = []
        for m in mats:
            x = rows.get(m, {})
            cells.append("no pixels" if not x.get("pixels") else
                         f"{_db(x['psnr_db'])} / {x['max_abs']:.3g} / {_levels(x)}")
        lines.append(f"| {v} | " + " | ".join(cells) + " |")
    lines.append("")
    t = r.get("tuned")
    if t:
        from ..harness import tune
        lines += [f"## Tuned: the cheapest variant per material within {tune.budget_words(t['budget_space'], t['budget'])}",
                  "", f"Budget space: **{t['budget_space']}** ({SPACE_WORDS[t['budget_space']]}). A variant replaces "
                  "classic only where its per-sample time interval says it is cheaper beyond doubt (at a family-wise "
                  "1 %: equal costs keep classic); the rule that decided is in the last column and in the tuned "
                  "file's record.", ""]
        lines += ["| material | variant | PSNR dB | p99 levels | time / classic | why | rule |",
                  "|---|---|---|---|---|---|---|"]
        for m, c in t["choice"].items():
            ratio = "—" if c.get("ratio") is None else f"{c['ratio']:.3f}"
            if c.get("interval"):
                ratio += f" [{c['interval'][0]:.2f}, {c['interval'][1]:.2f}]"
            lv = "—" if c.get("levels_p99") is None else str(c["levels_p99"])
            lines.append(f"| {m} | {c['variant']} | {_db(c['psnr_db'])} | {lv} | {ratio} | {c['why']} | "
                         f"{c.get('rule', '')} |")
        if t["status"] != "ok":
            lines += ["", f"The tuned render failed: {t.get('error')}"]
        else:
            lines += ["", f"The tuned scene (all the choices together), rendered once and saved as "
                          f"`{Path(t['tuned_file']).name}`:", "",
                      "| against | PSNR dB | max abs | 8-bit px differ | per material (PSNR dB / p99 levels) |",
                      "|---|---|---|---|---|"]
            for against in ("classic", "native"):
                a = t.get(f"against_{against}")
                if a:
                    per = ", ".join(f"{m} {_db(x.get('psnr_db'))} / {x.get('display', {}).get('levels_p99', '—')}"
                                    for m, x in a["per_material"].items() if x.get("pixels"))
                    lines.append(f"| {against} | {_db(a['psnr_db'])} | {a['max_abs']:.3g} | "
                                 f"{a['share_8bit_differs']:.1%} | {per} |")
        lines.append("")
    return lines


def _html(lines: list[str]) -> str:
    """Markdown lines as HTML (``compare_report.md_html``)."""
    return cr.md_html("\n".join(lines))


def to_markdown(r: dict) -> str:
    return cr.to_markdown(r, intro_lines(r), section_lines(r))


def to_html(r: dict) -> str:
    tuned = r.get("tuned") or {}
    img = (f"<div><img src='{html.escape(tuned['image'])}' alt='tuned' style='max-width:400px'>"
           "<div class='cap'>the tuned scene</div></div>") if tuned.get("image") else ""
    return cr.to_html(r, _html(intro_lines(r)), _html(section_lines(r)) + img)


def write(out: Path, r: dict) -> None:
    cr.write(out, r, to_markdown, to_html)
