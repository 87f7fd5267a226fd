"""The paper's accuracy table: ``perturbed-brdf sine-report --out DIR``.

Writes ``sine_report.md``, ``sine_report.json``, ``sine_error.png`` (relative and absolute
error of each method against angle, like the paper's Fig. 2-4) and ``radiance_error.png``
(worst specular radiance error against angle for n = 5, 50, 500, 1000).
"""
from __future__ import annotations

import json
import platform
from pathlib import Path

import numpy as np

from ..core import accuracy, sines
from ..core.io_atomic import atomic_write_text, atomic_save_figure
from . import sine_cost

RADIANCE_EXPONENTS = (5, 50, 500, 1000)


def build(with_cost: bool = True, grid: int = accuracy.GRID) -> dict:
    """Every number of the report, as plain JSON-ready data (``grid``: points per dense grid)."""
    methods = []
    for m in sines.SINE_METHODS:
        row = {"name": m.name, "source": m.source, "summary": m.summary,
               "ops": m.ops.as_dict(), "cost": m.ops.cost()}
        row.update(accuracy.method_errors(m.name, grid))
        row["worst_radiance_error"] = {str(n): accuracy.worst_radiance_error(m.name, n)
                                       for n in RADIANCE_EXPONENTS}
        methods.append(row)
    flags = accuracy.pareto_front([(r["ops"]["total"], r["max_abs_error_highlight"]) for r in methods])
    for r, f in zip(methods, flags):
        r["pareto_ops_vs_highlight_error"] = f
    dominates = {}
    for r in methods:
        if r["source"] != "ours":
            continue
        dominates[r["name"]] = [p["name"] for p in methods if p["source"] == "paper"
                                and r["ops"]["total"] <= p["ops"]["total"]
                                and r["max_abs_error_highlight"] < p["max_abs_error_highlight"]]
    report = {
        "claims": accuracy.claim_results(grid),
        "heron4_closed_form_vs_iterations_max_abs": accuracy.heron4_closed_form_vs_iterations(grid),
        "methods": methods,
        "ours_dominate": dominates,
        "highlight_max_deg": sines.HIGHLIGHT_MAX_DEG,
        "cost_weights": sines.COST_WEIGHTS,
        "grid_points": grid,
        "errors_are": "fractions (not percent); reference: float64 sqrt",
        "machine": {"python": platform.python_version(), "numpy": np.__version__,
                    "platform": platform.platform()},
    }
    report["cost"] = sine_cost.measure() if with_cost else {"skipped": "--no-cost"}
    return report


def _pct(x: float) -> str:
    return f"{100 * x:.3g} %"


def to_markdown(r: dict) -> str:
    lines = ["# Sine-from-cosine approximations: the paper's claims and our measurements", "",
             "All errors on dense float64 grids "
             f"({r['grid_points']:,} points) against float64 sqrt. Rerun: "
             "`perturbed-brdf sine-report --out DIR`.", "",
             "## The paper's claims", "",
             "| claim | method | range | metric | paper | measured | reproduced |",
             "|---|---|---|---|---|---|---|"]
    for c in r["claims"]:
        var = "cos g" if c["variable"] == "cos" else "sin² g"
        rng = f"{'(' if c['lo_open'] else '['}{c['lo']}, {c['hi']}]"
        fmt = _pct if c["metric"] == "max_rel" else (lambda x: f"{x:.3g}")
        lines.append(f"| `{c['id']}` | {c['method']} | {var} ∈ {rng} | {c['metric']} | "
                     f"{fmt(c['paper'])} | {fmt(c['measured'])} | {'yes' if c['reproduced'] else '**no**'} |")
    lines += ["", f"Heron-4 closed form (eq. 8) against four plain Heron steps: max difference "
              f"{r['heron4_closed_form_vs_iterations_max_abs']:.2g} (the paper: identical).", "",
              "## Every method", "",
              f"Highlight range: g ≤ {r['highlight_max_deg']:.1f}° (cos^n g ≥ 1/255 for n ≥ 20). "
              "Relative errors where sin² g ≥ 3e-4. Worst radiance error: specular, light "
              "strength 1, offsets up to 30°, every visible base angle.", "",
              "| method | source | ops (mul/add/div/sqrt/cmp/load/other = total) | max abs | max abs, highlight | "
              "max rel | max abs, highlight, float32 | worst radiance n=5 / 50 / 1000 | Pareto |",
              "|---|---|---|---|---|---|---|---|---|"]
    for m in r["methods"]:
        o = m["ops"]
        ops = f"{o['mul']}/{o['add']}/{o['div']}/{o['sqrt']}/{o['cmp']}/{o['load']}/{o['other']} = {o['total']}"
        wr = m["worst_radiance_error"]
        lines.append(f"| `{m['name']}` | {m['source']} | {ops} | {m['max_abs_error']:.2e} | "
                     f"{m['max_abs_error_highlight']:.2e} | {_pct(m['max_rel_error'])} | "
                     f"{m['max_abs_error_highlight_f32']:.2e} | {wr['5']:.2g} / {wr['50']:.2g} / {wr['1000']:.2g} | "
                     f"{'yes' if m['pareto_ops_vs_highlight_error'] else ''} |")
    lines += ["", "Our variants against the paper's (fewer or equal ops and a smaller highlight-range error):", ""]
    for name, dom in r["ours_dominate"].items():
        lines.append(f"- `{name}` dominates: {', '.join(f'`{d}`' for d in dom) or 'none'}")
    cost = r["cost"]
    lines += ["", "## Cost per evaluation (compiled C, float32)", ""]
    if "skipped" in cost:
        lines.append(f"Skipped: {cost['skipped']}.")
    else:
        lines += [f"CPU: {cost['cpu']}; {cost['compiler']}; `{' '.join(cost['cflags'])}`; "
                  f"{cost['elements']:,} elements, {cost['statistic']} of {cost['repeats']}.", "",
                  "The paper's figures (Core 2): " + ", ".join(
                      f"{k} {v} cycles" for k, v in accuracy.PAPER_CYCLES.items()) + ".", "",
                  "| method | ns/eval throughput | ratio to exact | ns/eval latency | ratio to exact |",
                  "|---|---|---|---|---|"]
        for m in cost["methods"]:
            lines.append(f"| `{m['name']}` | {m['ns_throughput']:.3f} | {m['ratio_throughput_to_exact']:.2f} | "
                         f"{m['ns_latency']:.3f} | {m['ratio_latency_to_exact']:.2f} |")
    lines += ["", "Plots: `sine_error.png`, `radiance_error.png`.", ""]
    return "\n".join(lines)


def _styles():
    return {m.name: ("-" if m.source != "ours" else "--") for m in sines.SINE_METHODS}


def plot_sine_error(path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = np.linspace(0.0, 90.0, 20001)
    c = np.cos(np.radians(g))
    ref = np.sqrt((1 - c) * (1 + c))
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 5), constrained_layout=True)
    styles = _styles()
    for m in sines.SINE_METHODS:
        if m.name == "exact":
            continue
        err = np.abs(m(c) - ref)
        with np.errstate(all="ignore"):
            rel = np.where(ref > 0, err / ref, np.nan)
        ax1.semilogy(g, np.maximum(rel, 1e-9), styles[m.name], label=m.name, lw=1)
        ax2.semilogy(g, np.maximum(err, 1e-12), styles[m.name], label=m.name, lw=1)
    for ax, title in ((ax1, "relative error of sin g"), (ax2, "absolute error of sin g")):
        ax.axvline(sines.HIGHLIGHT_MAX_DEG, color="grey", lw=0.8, ls=":")
        ax.set_xlabel("g (degrees)")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    ax2.legend(fontsize=8)
    atomic_save_figure(fig, path)
    plt.close(fig)


def plot_radiance_error(path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(RADIANCE_EXPONENTS), figsize=(18, 4.5), constrained_layout=True)
    styles = _styles()
    g = np.linspace(0.0, 60.0, 601)
    for ax, n in zip(axes, RADIANCE_EXPONENTS):
        for m in sines.SINE_METHODS:
            if m.name == "exact":
                continue
            e = accuracy.radiance_error_curve(m.name, n, g)
            ax.semilogy(g, np.maximum(e, 1e-9), styles[m.name], label=m.name, lw=1)
        ax.axhline(0.5 / 255, color="k", lw=0.8, ls=":")
        ax.set_title(f"n = {n}: worst specular error")
        ax.set_xlabel("base angle g (degrees)")
        ax.set_ylim(1e-7, 2)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("|error| (light strength 1); dotted: 0.5/255")
    axes[-1].legend(fontsize=8)
    atomic_save_figure(fig, path)
    plt.close(fig)


def write(out: Path, with_cost: bool = True, grid: int = accuracy.GRID) -> dict:
    """Build the report and write its four files into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    r = build(with_cost, grid)
    atomic_write_text(out / "sine_report.json", json.dumps(r, indent=2))
    atomic_write_text(out / "sine_report.md", to_markdown(r))
    plot_sine_error(out / "sine_error.png")
    plot_radiance_error(out / "radiance_error.png")
    return r
