"""``perturbed-brdf compare --scene-file FILE``: the comparison on a user's own scene.

Three worker processes (``compare_worker``), each opening the scene afresh: the *quality* worker
opens FILE, converts every material it can for every variant (each map baked once), saves that
as a variants file in a temporary folder, and renders native, classic and every variant at the
file's camera, plus the flat-colour render that attributes pixels to materials; the *timing*
worker opens the variants file and times every variant by the timing protocol; with ``--tune``
the *tune* worker opens it again, keeps each material's chosen twin only, saves DIR/tuned.blend
(the scene otherwise as the file had it) and renders it once. FILE itself is only read.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from . import refusal
from .refusal import Refused
from .runner import Progress, finish, plan, quiet_sample, race_errors, run_worker

QUICK_WIDTH = 128
#: Timed renders show the same view at no more pixels than this: the same mix of materials, so
#: the same per-sample ratios, at a fraction of the full frame's cost. Measured on the example
#: scene: a 320x240 frame costs about 0.4 s a sample with OSL (16 samples 7.9 s, one 1.3 s), and
#: a sweep renders 19 samples; at 128x96 a sweep took about 5 s, each render's fixed cost (OSL's
#: shader compilation) about 1.0 s of it.
TIMING_PIXELS = 128 * 96
#: The timed phase's default budget on a scene file, short: a six-variant compare at 320x240 and
#: 16 spp is at the protocol's floor already (two pairs a variant, whatever the budget: 129 s).
TIME_BUDGET_S = 60.0


@dataclass(frozen=True)
class FileSpec:
    """What the report needs of the scene (the built-in scenes' ``SceneSpec`` has the same)."""

    name: str
    title: str
    notes: str


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check(args: argparse.Namespace, *, sines, repeats, budget_s: float, resolution, samples: int,
          scene_checked: bool = True) -> dict:
    """Check the arguments (``Refused``: one line) and return ``compare_scene``'s keyword
    arguments; see ``compare`` (and its ``settings`` for ``scene_checked``)."""
    from ..harness import scenes, tune
    src = refusal.scene_file(args.scene_file) if scene_checked else Path(args.scene_file)
    for name, given in (("scene", args.scenes != list(scenes.SCENES)), ("height", args.height),
                        ("normal", args.normal), ("instructions", args.instructions),
                        ("exponents", args.exponents), ("no-shadows", getattr(args, "no_shadows", False)),
                        ("maps", getattr(args, "maps", "packed") != "packed"), ("variants", getattr(args, "variants", None)),
                        ("filtered", getattr(args, "filtered", False)),
                        ("truth-samples", getattr(args, "truth_samples", None) is not None)):
        if given:
            why = {"exponents": " (each material's roughness gives its exponent)",
                   "no-shadows": " (EEVEE renders with the file's own settings, its shadows as saved)"}.get(name, "")
            raise Refused(f"--{name} does not apply with --scene-file{why}")
    space = args.budget_space or "display"
    budget = tune.default_budget(space) if args.budget is None else args.budget
    if space == "linear" and not budget >= 1.0:
        raise Refused(f"--budget in the linear space is a PSNR in dB against classic (for example "
                      f"{tune.DEFAULT_BUDGET_DB:g}), not {budget:g}")
    if space == "display" and not 0 <= budget < 255:
        raise Refused(f"--budget in the display space is in 8-bit levels, 0 to 254 (for example "
                      f"{tune.DEFAULT_BUDGET_LEVELS:g}), not {budget:g}")
    timed_phase = not getattr(args, "no_timing", False)
    if args.tune and not timed_phase:
        raise Refused("--tune picks the cheapest variant within the budget, which needs the timed phase; "
                      "drop --no-timing")
    out = Path(args.out)  # writable: compare.run checks it
    if os.path.realpath(out / "tuned.blend") == os.path.realpath(src):
        raise Refused(f"{src}: the tuned scene would be written over it; choose another --out")
    return dict(src=src, camera=args.camera, frame=args.frame, methods=args.methods, sines=sines,
                repeats=repeats, time_budget_s=budget_s, threads=args.threads, strict=args.strict,
                resolution=resolution, samples=samples, quick=args.quick, tune=args.tune,
                budget=budget, budget_space=space, stall_timeout=args.stall_timeout,
                timed_phase=timed_phase, engine=getattr(args, "engine", "cycles"),
                device=getattr(args, "device", "cpu"))


def run(args: argparse.Namespace, kw: dict) -> int:
    """Compare and write the report with ``check``'s arguments; a file that cannot be compared
    (no camera, nothing to convert) is refused, and the folder this run made goes again."""
    out = Path(args.out)
    with refusal.new_folder(out):
        try:
            report = compare_scene(out, **kw)
        except (ValueError, RuntimeError) as e:
            raise Refused(str(e)) from None
    extra = f"; tuned scene: {out / 'tuned.blend'}" if report.get("tuned", {}).get("status") == "ok" else ""
    return finish(report, out, args.strict, extra)


def _failure(result: dict) -> str:
    """A worker's one-line reason from its result (every variant carries the same one)."""
    errs = [r.get("error") for k, r in result.items() if not k.startswith("_") and r.get("error")]
    return errs[0] if errs else "the worker wrote no record"


def _timed(base: dict, record: dict, spec, variants, quality: dict, repeats, time_budget_s: float,
           stall_timeout: float) -> dict:
    """The timed phase: every variant raced against classic on the converted file."""
    from ..harness import timing
    pg = Progress((2 * len(variants) - 3) * (repeats or timing.MIN_PAIRS), "timed", "sweeps", budget_s=time_budget_s)
    timed = run_worker(dict(base, mode="timing", scene_file=base["variants_file"], twins=record["twins"],
                            max_pixels=TIMING_PIXELS, failed=record.get("failed", {}), result=str(Path(base["work"]) / "timing.json"),
                            errors=race_errors(spec, [base["exponents"][0]], variants, quality)), pg, stall_timeout=stall_timeout)
    pg.close()
    return timed


def compare_scene(out: Path, src: Path, *, camera, frame, methods, sines, repeats, time_budget_s: float,
                  threads: int, strict: bool, resolution, samples: int, quick: bool, tune: bool,
                  budget: float, budget_space: str, stall_timeout: float, timed_phase: bool = True,
                  engine: str = "cycles", device: str = "cpu") -> dict:
    """The report on ``src`` (see the module's docstring); raises ``ValueError`` with one line
    when the file cannot be compared (no camera, nothing to convert). ``timed_phase`` False:
    errors only (the report has no time columns). ``engine`` "eevee": node twins, every row
    rendered in EEVEE with the file's own EEVEE settings (the material-ID pass stays Cycles');
    "svm": node twins and native in Cycles SVM, the GPU's shader program."""
    from ..harness import scenes, timing, tune as tuning
    from ..reports import compare_report, scene_report

    t0 = time.perf_counter()
    src = src.resolve()
    digest = sha256(src)
    spec = FileSpec(name="file", title=src.name, notes=f"sha256 {digest}")
    variants = plan(methods, sines)
    e = scene_report.EXPONENT
    out.mkdir(parents=True, exist_ok=True)
    renders = out / "renders" / spec.name
    renders.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="pb_scene_") as tmp:
        tmp = Path(tmp)
        base = {"scene": spec.name, "exponents": [e], "variants": variants, "out": str(renders), "work": str(tmp),
                "camera": camera, "frame": frame, "resolution": list(resolution) if resolution else None,
                "width": QUICK_WIDTH if quick and not resolution else None,
                "samples": samples, "threads": threads, "repeats": repeats, "time_budget_s": time_budget_s,
                "variants_file": str(tmp / "variants.blend"), "engine": engine, "device": device,
                "hard_budget": quick and engine == "eevee"}
        pg = Progress(len(variants), "quality renders (the conversion first)")
        quality = run_worker(dict(base, mode="quality", scene_file=str(src), result=str(tmp / "quality.json")),
                             pg, stall_timeout=stall_timeout)
        pg.close()
        if "_error" in quality:
            raise ValueError(f"{src.name}: {quality['_error']}")
        record = quality.get("_scene")
        if record is None:
            raise ValueError(f"{src.name}: {_failure(quality)}")
        if not record["converted"]:
            why = "; ".join(f"{n!r} {r}" for n, r in record["left"].items()) or "it has no material on a mesh"
            raise ValueError(f"{src.name}: no material can be converted: {why}")
        t1 = time.perf_counter()
        load_before = quiet_sample()
        timed = _timed(base, record, spec, variants, quality, repeats, time_budget_s, stall_timeout) if timed_phase else {}
        t2 = time.perf_counter()
        settings = {"resolution": record["prepared"]["resolution"], "samples": samples, "repeats": repeats,
                    "time_budget_s": time_budget_s, "threads": threads, "jobs": 1, "quick": quick,
                    "methods": list(methods), "sines": list(sines), "budget": budget, "budget_space": budget_space,
                    "statistic": timing.STATISTIC, "order": timing.ORDER, "device": device.upper(), "engine": engine,
                    "shading_system": scenes.ENGINE_SHADING[engine],
                    **({"eevee": record["prepared"]["eevee"]} if engine == "eevee" else {})}
        report = compare_report.build(out, [spec], {spec.name: [e]}, variants, {spec.name: quality},
                                      {spec.name: timed}, budget=budget, load_before=load_before, strict=strict,
                                      settings=settings, auto=False)
        scene_report.add_scene(report, record, {"name": src.name, "path": str(src), "sha256": digest}, quality)
        if tune:
            rows = {v["name"]: v for v in report["scenes"][0]["exponents"][0]["variants"]}
            clock = report["timing"]["primary_clock"]
            intervals = {n: (r.get("timing") or {}).get(f"per_sample_{clock}") for n, r in rows.items()}
            per = {n: m for n, m in report["per_material"].items() if rows[n]["role"] == "variant"}
            choice = tuning.choose(per, intervals, budget, [v["name"] for v in variants], space=budget_space)
            pg = Progress(1, "tuned render")
            tuned = run_worker(dict(base, mode="tune", scene_file=base["variants_file"], twins=record["twins"],
                                    choice={m: c["variant"] for m, c in choice.items()},
                                    rules={m: {"variant": c["variant"], "rule": c["rule"], "why": c["why"],
                                               "budget": tuning.budget_words(budget_space, budget)}
                                           for m, c in choice.items()},
                                    tuned_file=str(out / "tuned.blend"), result=str(tmp / "tune.json")),
                               pg, stall_timeout=stall_timeout)
            pg.close()
            if "status" not in tuned:  # the worker failed: every "variant" carries the reason
                tuned = {"status": "error", "error": _failure(tuned)}
            scene_report.add_tuned(report, choice, tuned, quality, out)
        t3 = time.perf_counter()
    report["durations"] = {"quality_s": round(t1 - t0, 1), "timing_s": round(t2 - t1, 1),
                           **({"tune_s": round(t3 - t2, 1)} if tune else {}),
                           "report_s": round(time.perf_counter() - t3, 1), "total_s": round(time.perf_counter() - t0, 1)}
    scene_report.write(out, report)
    return report
