"""The figures of docs/cycles_shadows.md: the node material in Cycles (SVM, the shader program of
every GPU, run on the CPU) with Cycles' own shadows, against Cycles' Diffuse BSDF + Normal Map and
the OSL backend: per lamp type, soft lamps, two lamps, a plain world, a Khronos model, and cost.

    .venv/bin/python scripts/cycles_shadow_figures.py [box soft two world khronos cost]   (about 4 min)
    .venv-bpy-4.2.23/bin/python scripts/cycles_shadow_figures.py box                        (each Blender)

Renders in fresh bpy processes (the scenes of tests/inside_blender/cycles_shadow_cases.py) and
judges them with the tests' measures (tests/shadow_measures.py)."""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from conftest import BPY_VERSION_STR, call_in_blender  # noqa: E402
from shadow_measures import judge  # noqa: E402

KINDS = ("sun", "point", "spot", "area")
HEAD = "| case | p99 | max | IoU | shadow px | judged px |\n|---|---|---|---|---|---|"


def _load(r):
    with np.load(r["npz"]) as z:
        r["renders"] = {k: z[k].mean(axis=-1).astype(np.float64) for k in z.files}
    return r


def _row(name, m):
    return (f"| {name} | {100 * m['p99']:.2f} % | {100 * m['max']:.1f} % | {m['iou']:.4f} | {m['shadow_px']} | "
            f"{m['judged']} of {m['lit']} |")


def _pairs(r, kind, pairs):
    for label, ours, ref, pair in pairs:
        print(_row(f"{kind}, {label}", judge(r, kind, f"{kind}/{ours}", f"{kind}/{ref}", pair=pair)))


BOTH = (("diffuse, shadows on, against Diffuse BSDF", "ours/on", "ref/on", "ref"),
        ("highlight, shadows on, against OSL", "spec/on", "osl/on", "osl"),
        ("diffuse, shadows off, against Diffuse BSDF", "ours/off", "ref/off", "ref"),
        ("highlight, shadows off, against OSL", "spec/off", "osl/off", "osl"))


def box(tmp):
    r = _load(call_in_blender("cycles_shadow_cases.box_on_plane", tmp, KINDS, 96, 16, timeout=900))
    print(f"\nBox on plane, Blender {BPY_VERSION_STR}, {r['res']} px, 16 samples\n\n{HEAD}")
    for kind in KINDS:
        _pairs(r, kind, BOTH[:2])
    print(_row("sun, the emission surface of before (power check)", judge(r, "sun", "sun/ours/stale", "sun/ref/on")))


def soft(tmp):
    r = _load(call_in_blender("cycles_shadow_cases.soft", tmp, 96, 64, timeout=900))
    print(f"\nSoft lamps (sun 5 degrees, point radius 0.2 m), Blender {BPY_VERSION_STR}, 64 samples: the node "
          f"material's penumbra against the OSL backend's one ray to the centre\n\n{HEAD}")
    for kind in ("sun", "point"):
        _pairs(r, kind, BOTH[1:2])


def two(tmp):
    r = _load(call_in_blender("cycles_shadow_cases.two_lamps", tmp, timeout=900))
    print(f"\nTwo lamps (sun + point, each one's shadow in the other's light), Blender {BPY_VERSION_STR}, "
          f"256 samples: {r['case']}\n\n{HEAD}")
    _pairs(r, "two", BOTH)


def world(tmp):
    r = _load(call_in_blender("cycles_shadow_cases.world", tmp, timeout=900))
    print(f"\nA plain grey world (0.3) and the sun, Blender {BPY_VERSION_STR}, 256 samples\n\n{HEAD}")
    _pairs(r, "world", BOTH + (("highlight, shadows on, uncompensated, against OSL", "naive/on", "osl/on", "osl"),))


def khronos(tmp):
    got = {}
    for backend in ("nodes", "osl"):
        r = call_in_blender("cycles_shadow_cases.khronos", tmp, backend, timeout=900)
        with np.load(r["npz"]) as z:
            got[backend] = {k: z[k].mean(axis=-1).astype(np.float64) for k in z.files}
    off = got["osl"]["off"]
    lit = off > 0.02 * np.percentile(off, 99)
    print(f"\nNormalTangentTest converted, its sun's shadow on, Blender {BPY_VERSION_STR}: nodes (SVM) against OSL")
    for state in ("on", "off"):
        ours, ref = got["nodes"][state], got["osl"][state]
        rel = np.abs(ours - ref) / np.maximum(ref, 0.05 * np.median(ref[lit]))
        print(f"- sun shadow {state}: p99 {100 * np.percentile(rel[lit], 99):.2f} %, max {100 * rel[lit].max():.1f} % "
              f"({lit.sum()} lit px, {int((lit & (got['osl']['on'] < 0.5 * off)).sum())} in the sun's shadow)")


def cost(tmp):
    r = call_in_blender("cycles_shadow_cases.cost", tmp, timeout=900)
    t = {k: np.array(v) for k, v in r["times_s"].items()}
    base = t["Diffuse BSDF + Normal Map"]
    print(f"\nCost, Blender {BPY_VERSION_STR}: box scene, sun, {r['res']} px, {r['samples']} samples, "
          f"{r['threads']} threads, {len(base)} interleaved rounds\n\n| material | s a render (median) | "
          "over Diffuse BSDF + Normal Map (median, min-max of the rounds) |\n|---|---|---|")
    for name, v in t.items():
        q = v / base
        print(f"| {name} | {np.median(v):.3f} | {np.median(q):.2f} ({q.min():.2f}-{q.max():.2f}) |")


if __name__ == "__main__":
    parts = sys.argv[1:] or ["box", "soft", "two", "world", "khronos", "cost"]
    with tempfile.TemporaryDirectory(prefix="pb_cycles_shadows_") as d:
        for p in parts:
            globals()[p](d)
