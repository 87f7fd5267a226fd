"""The library's report of a batch: DIR/report.md, report.html, report.json (and library.png).

One row per input, from each task's recorded result (this run's or an earlier one's):
- bake: the map, its layout, size and bake time;
- convert: the asset, the materials converted and those left, with the reason;
- compare: per asset and material, the tuned choice (its speed and error) or, untimed, the
  variant closest to classic; the plot shows every variant's display error across the library.
"""
from __future__ import annotations

import html
from pathlib import Path

from ..core.io_atomic import atomic_write_text, shallow_json
from .compare_report import _clean, md_html

TITLES = {"bake": "Batch bake", "convert": "Batch convert", "compare": "Batch compare"}


def build(kind: str, results: list, tasks, *, ran: int, skipped: int, wall_s: float, workers: str,
          job_args: list[str]) -> dict:
    """The report's record: ``results`` (None where an input has none yet) beside ``tasks``."""
    rows = []
    for t, r in zip(tasks, results):
        if r is None:
            r = {"input": str(t.src), "output": str(t.out), "ok": False, "pending": True,
                 "message": f"{t.src}: not done (interrupted; run the batch again)"}
        rows.append({**r, "name": t.src.name})
    return {"kind": kind, "rows": rows, "ran": ran, "skipped": skipped, "wall_s": round(wall_s, 1),
            "workers": workers, "job_args": job_args,
            "ok": sum(r["ok"] for r in rows), "pending": sum(bool(r.get("pending")) for r in rows),
            "failed": sum(not r["ok"] and not r.get("pending") for r in rows)}


def _bake_lines(rows: list) -> list[str]:
    out = ["| map | output | layout | size | seconds | warnings |", "|---|---|---|---|---|---|"]
    for r in rows:
        d = r.get("detail") or {}
        out.append(f"| {r['name']} | {Path(r['output']).name} | {d.get('layout', '')} | {d.get('width')}x{d.get('height')} "
                   f"| {r.get('seconds', 0):.2f} | {'; '.join(d.get('warnings') or []) or 'none'} |")
    return out


def _convert_lines(rows: list) -> list[str]:
    out = ["| asset | output | converted | left, and why | seconds |", "|---|---|---|---|---|"]
    for r in rows:
        d = r.get("detail") or {}
        conv = ", ".join(d.get("converted", {})) or "none"
        left = "; ".join(f"{m}: {why}" for m, why in d.get("left", {}).items()) or "none"
        out.append(f"| {r['name']} | {Path(r['output']).name} | {conv} | {left} | {r.get('seconds', 0):.1f} |")
    return out


def _error(m: dict) -> str:
    lv, db = m.get("levels_p99"), m.get("psnr_db")
    return f"{lv} levels p99, {db:.1f} dB" if lv is not None and db is not None else "n/a"


def closest(variants: dict) -> tuple[str, dict]:
    """The variant nearest classic as displayed (fewest levels at the 99th percentile)."""
    def k(item):
        m = item[1]
        return (m.get("levels_p99") is None, m.get("levels_p99") or 0, -(m.get("psnr_db") or -1e9))
    return min(((n, m) for n, m in variants.items() if n != "native"), key=k)


def _compare_lines(rows: list) -> list[str]:
    out = ["| asset | material | choice | time / classic | error against classic | why |", "|---|---|---|---|---|---|"]
    for r in rows:
        d = r.get("detail") or {}
        choice = d.get("choice") or {}
        for mat, variants in sorted((d.get("per_material") or {}).items()):
            if mat in choice:
                c = choice[mat]
                iv = c.get("interval")
                ratio = f"{c['ratio']:.3g}" + (f" [{iv[0]:.3g}, {iv[1]:.3g}]" if iv else "")
                err = _error(variants.get(c["variant"], {})) if c["variant"] != "classic" else "0 (the reference)"
                out.append(f"| {r['name']} | {mat} | {c['variant']} (tuned) | {ratio} | {err} | {c.get('why', '')} |")
            elif variants:
                name, m = closest(variants)
                out.append(f"| {r['name']} | {mat} | {name} (closest; not tuned) | not timed | {_error(m)} | "
                           f"the variant nearest classic as displayed |")
    return out


def to_markdown(r: dict) -> str:
    """The report as Markdown: the summary, the table of the kind, the failures."""
    lines = [f"# {TITLES[r['kind']]}", "",
             f"{r['ok']} of {len(r['rows'])} input(s) ok, {r['failed']} failed"
             + (f", {r['pending']} not done (interrupted)" if r["pending"] else "") + f"; {r['ran']} run now, "
             f"{r['skipped']} unchanged since an earlier run (their rows are from it). "
             f"{r['wall_s']:g} s on {r['workers'] or 'no workers (nothing to do)'}.", ""]
    c = r.get("client") or {}
    if c.get("before_first_task_s") is not None:
        lines += [f"The client (this command): {c['before_first_task_s']:.2f} s from its start to the first task "
                  f"sent, {c['record_s']:.2f} s recording results.", ""]
    if r["job_args"]:
        lines += [f"Job options: {' '.join(r['job_args'])}", ""]
    if r["kind"] == "compare" and any(x["ok"] for x in r["rows"]):
        lines += ["![every variant's display error, across the library](library.png)", ""]
    good = [x for x in r["rows"] if x["ok"]]
    if good:
        lines += {"bake": _bake_lines, "convert": _convert_lines, "compare": _compare_lines}[r["kind"]](good) + [""]
    for title, rows in (("Failed", [x for x in r["rows"] if not x["ok"] and not x.get("pending")]),
                        ("Not done", [x for x in r["rows"] if x.get("pending")])):
        if rows:
            lines += [f"## {title}", ""] + [f"- {x['message']}" for x in rows] + [""]
    return "\n".join(lines)


def plot(r: dict, path: Path) -> None:
    """Compare: each material's display error (99th percentile, 8-bit levels) for every variant,
    one colour an asset."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ..core.io_atomic import atomic_save_figure
    variants = sorted({v for x in r["rows"] if x["ok"] for m in (x.get("detail") or {}).get("per_material", {}).values()
                       for v in m if v != "native"})
    fig, ax = plt.subplots(figsize=(max(6.0, 0.45 * len(variants) + 2), 4.2))
    series = [(x["name"], mat, per) for x in r["rows"] if x["ok"]
              for mat, per in sorted(((x.get("detail") or {}).get("per_material") or {}).items())]
    top = 1.0
    for i, (name, mat, per) in enumerate(series):
        dx = 0.5 * (i + 0.5) / len(series) - 0.25  # side by side: equal errors stay visible
        pts = [(variants.index(v) + dx, m["levels_p99"]) for v, m in per.items()
               if v in variants and m.get("levels_p99") is not None]
        if pts:
            ax.plot(*zip(*pts), "o", ms=4, alpha=0.8, label=f"{name}: {mat}")
            top = max(top, max(y for _, y in pts))
    ax.set_ylim(-0.3, top * 1.6)
    ax.set_xticks(range(len(variants)), variants, rotation=60, ha="right", fontsize=7)
    ax.set_yscale("symlog", linthresh=1)
    ax.set_ylabel("8-bit levels off classic (99th percentile)")
    ax.set_title("every variant on every material of the library", fontsize=10)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    fig.tight_layout()
    atomic_save_figure(fig, path)
    plt.close(fig)


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip()[1:-1].split(" | ")]


def _block_html(block: list[str]) -> str:
    """A table (a row an input) or a list of failures written as HTML directly, as Python-Markdown
    writes them but in linear time and without reading a file name as markup (a library of ten
    thousand inputs took seconds through Markdown); anything else through Markdown."""
    if len(block) > 1 and all(ln.startswith("|") for ln in block) and block[1].startswith("|---"):
        block = html.escape("\n".join(block)).split("\n")  # at once: escaping adds no '|' and no line
        head = "".join(f"<th>{c}</th>" for c in _cells(block[0]))
        body = "\n".join("<tr>" + "".join(f"<td>{c}</td>" for c in _cells(ln)) + "</tr>" for ln in block[2:])
        return f"<table>\n<thead>\n<tr>{head}</tr>\n</thead>\n<tbody>\n{body}\n</tbody>\n</table>"
    if all(ln.startswith("- ") for ln in block):
        return "<ul>\n" + "\n".join(f"<li>{html.escape(ln[2:])}</li>" for ln in block) + "\n</ul>"
    return md_html("\n".join(block))


def to_html(r: dict, md: str | None = None) -> str:
    """The page; ``md``: the report's Markdown when it is made already."""
    blocks, cur = [], []
    for line in (md if md is not None else to_markdown(r)).split("\n") + [""]:
        if line:
            cur.append(line)
        elif cur:
            blocks.append(cur)
            cur = []
    return ("<!doctype html><html><head><meta charset='utf-8'>"
            f"<title>perturbed_brdf: {html.escape(TITLES[r['kind']].lower())}</title>"
            "<style>body{font-family:sans-serif;margin:1.5em;max-width:1400px}table{border-collapse:collapse;font-size:13px}"
            "td,th{border:1px solid #ccc;padding:2px 6px}img{max-width:100%}</style></head><body>"
            + "\n".join(_block_html(b) for b in blocks) + "</body></html>")


def write(out: Path, r: dict) -> None:
    """report.json, report.md, report.html (and library.png for compare); a plot that fails
    is named in the report."""
    if r["kind"] == "compare" and any(x["ok"] for x in r["rows"]):
        try:
            plot(r, out / "library.png")
        except Exception as ex:  # noqa: BLE001 - the tables must survive a plotting bug
            r["plot_error"] = f"{type(ex).__name__}: {ex}"
    try:
        text = shallow_json(r, 2)  # a row a line
    except ValueError:  # a NaN or an infinity: null in the file (rare; cleaning every row costs more than writing it)
        text = shallow_json(_clean(r), 2)
    atomic_write_text(out / "report.json", text)
    md = to_markdown(r)
    atomic_write_text(out / "report.md", md)
    atomic_write_text(out / "report.html", to_html(r, md))
