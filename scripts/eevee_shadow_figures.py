"""The figures of docs/eevee_shadows.md: the node material against EEVEE's own Diffuse BSDF +
Normal Map with EEVEE's shadows, per lamp type, two lamps, the point lamp's terms, and frame cost.

    .venv/bin/python scripts/eevee_shadow_figures.py [box two point worlds khronos cost]   (about 4 min)

Renders in fresh bpy processes (the scenes of tests/inside_blender/eevee_shadow_cases.py) and
judges them with the test's measures (tests/test_eevee_shadows.py)."""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from conftest import BPY_VERSION_STR, call_in_blender  # noqa: E402
import shadow_measures as measures  # noqa: E402
import test_eevee_shadows as judge  # noqa: E402

BOX = {"centre": (0.2, 0.1, 0.4), "edge": 0.8}


def _load(npz):
    with np.load(npz) as z:
        return {k: z[k].mean(axis=-1).astype(np.float64) for k in z.files}


def _row(name, m):
    return (f"| {name} | {100 * m['p99']:.2f} % | {100 * m['max']:.1f} % | {m['iou']:.4f} | {m['agree']:.4f} | "
            f"{m['shadow_px']} | {m['judged']} of {m['lit']} |")


HEAD = "| case | p99 | max | IoU | agree | shadow px | judged px |\n|---|---|---|---|---|---|---|"


def box(tmp):
    r = call_in_blender("eevee_shadow_cases.box_on_plane", tmp, ("sun", "point", "spot", "area"), 96, 0.1, True,
                        timeout=900)
    r["renders"] = _load(r["npz"])
    print(f"\nBox on plane, Blender {BPY_VERSION_STR}, {r['res']} px\n\n{HEAD}")
    for kind in judge.KINDS:
        print(_row(f"{kind}, shadows on", measures.judge(r, kind, f"{kind}/ours/on", f"{kind}/ref/on")))
        print(_row(f"{kind}, shadows off", measures.judge(r, kind, f"{kind}/ours/off", f"{kind}/ref/off")))
    print(_row("sun, branch removed", measures.judge(r, "sun", "sun/ours/stripped", "sun/ref/on")))
    for kind in judge.KINDS:  # against Principled + Normal Map (no specular): the error is its own
        r["renders"][f"{kind}/ref/on"] = r["renders"][f"{kind}/principled/on"]
        print(_row(f"{kind}, shadows on, against Principled", measures.judge(r, kind, f"{kind}/ours/on",
                                                                            f"{kind}/ref/on")))


def two(tmp):
    r = call_in_blender("eevee_shadow_cases.two_lamps", tmp, timeout=900)
    img = _load(r["npz"])
    r.update(renders=img, res=img["two/ref/on"].shape[0], half=2.0, box=BOX)
    print(f"\nTwo lamps (sun + point), Blender {BPY_VERSION_STR}: {r['case']}\n\n{HEAD}")
    print(_row("both, shadows on", measures.judge(r, "two", "two/ours/on", "two/ref/on")))
    print(_row("both, shadows off", measures.judge(r, "two", "two/ours/off", "two/ref/off")))
    on, off, ours = img["two/ref/on"], img["two/ref/off"], img["two/ours/on"]
    ratio = on / np.maximum(off, 1e-9)
    one = measures.plane(r) & (ratio > 0.1) & (ratio < 0.9)  # one lamp's shadow in the other's light
    rel = (ours - on)[one] / on[one]
    print(f"\npixels in one lamp's shadow only ({one.sum()}): signed error median {100 * np.median(rel):+.2f} %, "
          f"p1 {100 * np.percentile(rel, 1):+.2f} %, p99 {100 * np.percentile(rel, 99):+.2f} %")
    both, parts = img["spec/both"], img["spec/sun"] + img["spec/point"]
    lit = measures.plane(r) & (parts > 0.02 * np.percentile(parts, 99))
    rel = (both - parts) / np.maximum(parts, 0.05 * np.median(parts[lit]))
    print(f"with a specular lobe (ks 0.5, n 50), both lamps against the sum of one-lamp renders: p99 "
          f"{100 * np.percentile(np.abs(rel[lit]), 99):.2f} %, max {100 * np.abs(rel[lit]).max():.1f} %; "
          f"in one lamp's shadow only p99 {100 * np.percentile(np.abs(rel[one & lit]), 99):.2f} %")


def point(tmp):
    r = call_in_blender("eevee_shadow_cases.point_lamp", tmp, timeout=900)
    img = _load(r["npz"])
    plane = measures.plane({"res": img[next(iter(img))].shape[0], "half": 2.0, "box": BOX})
    print(f"\nThe point lamp, EEVEE's shadows off, Blender {BPY_VERSION_STR}: p99 (mean signed) against EEVEE's "
          "Diffuse BSDF\n\n| light threshold | radius | soft falloff | ours, EEVEE branch | ours, no branch |\n"
          "|---|---|---|---|---|")
    for key in dict.fromkeys(k.rsplit("/", 1)[0] for k in img):
        ref = img[key + "/ref"]
        lit = plane & (ref > 0.02 * np.percentile(ref, 99))
        cells = []
        for which in ("branch", "no branch"):
            rel = (img[f"{key}/{which}"] - ref)[lit] / ref[lit]
            cells.append(f"{100 * np.percentile(np.abs(rel), 99):.2f} % ({100 * rel.mean():+.2f} %)")
        print("| " + " | ".join(key.split("/")) + " | " + " | ".join(cells) + " |")


def worlds(tmp):
    r = call_in_blender("eevee_shadow_cases.worlds", tmp, timeout=900)
    img = _load(r["npz"])
    plane = measures.plane({"res": img[next(iter(img))].shape[0], "half": 2.0, "box": BOX})
    print(f"\nThe branch against no branch, EEVEE's shadows off (its visibility should be 1), Blender "
          f"{BPY_VERSION_STR}; and the visibility in the box's shadow, shadows on (branch on / no branch)\n\n"
          "| world | p99 | mean signed | median visibility in the shadow | ours / EEVEE's Diffuse BSDF in the "
          "shadow (median) | EEVEE's own visibility there |\n|---|---|---|---|---|---|")
    b = img["plain/no branch"]
    lit = plane & (b > 0.02 * np.percentile(b, 99))
    shadow = lit & (img["plain/branch on"] < 0.5 * b)
    for name in dict.fromkeys(k.rsplit("/", 1)[0] for k in img):
        a, b = img[f"{name}/branch"], img[f"{name}/no branch"]
        rel = (a - b)[lit] / b[lit]
        seen = img[f"{name}/branch on"][shadow] / b[shadow]
        ratio = img[f"{name}/branch on"][shadow] / img[f"{name}/ref on"][shadow]
        own = img[f"{name}/ref on"][shadow] / img[f"{name}/ref off"][shadow]
        print(f"| {name} | {100 * np.percentile(np.abs(rel), 99):.2f} % | {100 * rel.mean():+.2f} % | "
              f"{np.median(seen):.3f} ({shadow.sum()} px) | {np.median(ratio):.3f} | {np.median(own):.3f} |")


def khronos(tmp):
    print(f"\nThe Khronos models, converted (nodes), diffuse only, sun + point lamp, Blender {BPY_VERSION_STR}\n\n{HEAD}")
    for model in ("NormalTangentTest", "NormalTangentMirrorTest"):
        r = call_in_blender("eevee_shadow_cases.khronos", tmp, model, timeout=900)
        img = _load(r["npz"])
        r["renders"] = img
        seen = img[f"{model}/ref/off"] > 0
        print(_row(f"{model}, shadows on", measures.judge(r, model, f"{model}/ours/on", f"{model}/ref/on", seen)))
        print(_row(f"{model}, shadows off", measures.judge(r, model, f"{model}/ours/off", f"{model}/ref/off", seen)))
    print(f"\n{r['case']}")


def routes(tmp):
    r = call_in_blender("eevee_shadow_cases.routes", tmp, timeout=900)
    r["renders"] = img = _load(r["npz"])
    print(f"\nWhich route serves EEVEE, the sun, Blender {BPY_VERSION_STR}: EEVEE's branch (shipped) against the "
          f"Cycles surface rendered by EEVEE\n\n{HEAD}")
    for name in ("branch", "route"):
        print(_row(f"{name}, diffuse, against Diffuse BSDF", measures.judge(r, "sun", f"sun/{name}/on", "sun/ref/on")))
    print(_row("route, highlight, against the branch", measures.judge(r, "sun", "sun/route spec/on",
                                                                       "sun/branch spec/on", pair="branch spec")))
    lit = measures.plane(r) & (img["sun/ref/off"] > 0.02 * np.percentile(img["sun/ref/off"], 99))
    # r = Direct / E, and the white diffuse's light E is the reference's over its colour (0.8)
    hi = lit & (img["sun/ref/on"] > 0) & (img["sun/branch spec/on"] > 8.0 * img["sun/ref/on"] / 0.8)
    print(f"\npixels whose ratio to the diffuse exceeds 8 (EEVEE's G-buffer clamp): {int(hi.sum())} of {int(lit.sum())}")


def cost(tmp):
    r = call_in_blender("eevee_shadow_cases.cost", tmp, timeout=900)
    print(f"\nFrame times, Blender {BPY_VERSION_STR} ({r['engine']}, {r['res']} px, 16 samples, software GL), "
          "interleaved rounds: (first frame, next frame) of a material made afresh")
    for name, t in r["times_s"].items():
        first, nxt = np.array(t).T
        print(f"- {name}: " + ", ".join(f"({a:.2f}, {b:.2f})" for a, b in t)
              + f"; median first {np.median(first):.2f} s, next {np.median(nxt):.2f} s")


if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as tmp:
        for what in sys.argv[1:] or ("box", "two", "point", "worlds", "khronos", "cost"):
            globals()[what](tmp)
