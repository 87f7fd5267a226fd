"""What the comparison jobs share (``compare`` on the built-in scenes, ``compare_scene`` on a
user's scene file): the variants to compare, the worker processes with one progress line and a
stall timeout, the errors racing needs, and the machine's load before timing."""
from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

DEFAULT_METHODS = ("isotropic", "signed", "exact")
TIME_BUDGET_S = 240.0
QUICK_TIME_BUDGET_S = 15.0
QUICK_SINES = ("exact", "cubic")  # the exact root and the paper's headline: under a minute
#: The default report's sines: the exact square root and the paper's two cheapest approximations
#: (cubic, its headline; heron2, its fastest). Measured, the sines of one method differ in cost by
#: a few instructions in 2 400 a sample, below what a clock resolves in minutes; our own
#: approximations (lut, heron4, cubic_u, heron2_tuned, rsqrt2) are left to --sines.
DEFAULT_SINES = ("exact", "cubic", "heron2")


#: The variants that know the map was filtered (``brdf.FILTERED``), compared where the renderer
#: mip-maps the maps (EEVEE, OSL's file textures) or with ``--filtered``: exact renormalized on
#: the map auto serves (cos_sin_tilt: always compared, auto's pick where a map is minified) and
#: on cos_dxdy (whose filtered offset is the filtered normal), Toksvig's exponent for exact and
#: for classic.
FILTERED_VARIANTS = (
    {"name": "exact/map renormalize", "method": "exact", "sine_g": "exact", "sine_dg": "map",
     "filtered": "renormalize"},
    {"name": "exact/map cos_dxdy renormalize", "method": "exact", "sine_g": "exact", "sine_dg": "map",
     "layout": "cos_dxdy", "filtered": "renormalize"},
    {"name": "exact/map cos_dxdy toksvig", "method": "exact", "sine_g": "exact", "sine_dg": "map",
     "layout": "cos_dxdy", "filtered": "toksvig"},
    {"name": "classic toksvig", "method": "classic", "sine_g": "exact", "sine_dg": "exact", "filtered": "toksvig"},
)
#: Filtered variants compared only when ``--variants`` names them: exact renormalized on the
#: normal layout, classic's own image as the offset map (what Convert's Auto reads where the
#: reads filter an integer map; on the built-in scenes' float maps it renders as cos_dxdy
#: renormalize does, so it is no default row).
NAMED_ONLY_VARIANTS = (
    {"name": "exact/map normal renormalize", "method": "exact", "sine_g": "exact", "sine_dg": "map",
     "layout": "normal", "filtered": "renormalize"},
)


def plan(methods, sines, filtered: bool = False, only=None, auto_row: bool = False) -> list[dict]:
    """The variants of every scene and exponent, reference first; ``filtered``: also the
    variants that know the map was filtered; ``auto_row``: at least the first of them, auto's
    pick where a map is minified; ``only``: keep these names (and the reference and native; a
    ``NAMED_ONLY_VARIANTS`` row only so, with ``filtered``),
    ``ValueError`` naming the choices for an unknown one."""
    out = _plan(methods, sines)
    out += [dict(v, role="variant") for v in FILTERED_VARIANTS
            if (filtered or (auto_row and v is FILTERED_VARIANTS[0]))
            and (v["method"] == "classic" or v["method"] in methods)]
    if only:
        out += [dict(v, role="variant") for v in NAMED_ONLY_VARIANTS
                if v["name"] in only and filtered and v["method"] in methods]
        names = [v["name"] for v in out]
        unknown = [n for n in only if n not in names]
        if unknown:
            raise ValueError(f"unknown variant {unknown[0]!r}; with these options choose from: "
                             + ", ".join(names[2:]))
        out = [v for v in out if v["role"] != "variant" or v["name"] in only]
    return out


def _plan(methods, sines) -> list[dict]:
    out = [{"name": "classic", "method": "classic", "sine_g": "exact", "sine_dg": "exact", "role": "reference"},
           {"name": "native", "method": "native", "sine_g": "", "sine_dg": "", "role": "context"}]
    for m in methods:
        for s in sines:
            out.append({"name": f"{m}/{s}", "method": m, "sine_g": s, "sine_dg": s, "role": "variant"})
        if m == "exact":  # sin dg as the map stores it: the four-channel map, and sin dg d itself
            out.append({"name": "exact/map", "method": "exact", "sine_g": "exact", "sine_dg": "map", "role": "variant"})
            out.append({"name": "exact/map cos_dxdy", "method": "exact", "sine_g": "exact", "sine_dg": "map",
                        "layout": "cos_dxdy", "role": "variant"})
    return out


class Progress:
    """One status line with an ETA for all workers together. With ``budget_s`` (the raced timing
    phase, whose sweeps are not known in advance) the ETA past ``total`` is what is left of it."""

    def __init__(self, total: int, label: str, unit: str = "renders", budget_s: float | None = None):
        self.total, self.label, self.unit, self.done = max(1, total), label, unit, 0
        self.budget_s = budget_s
        self.t0 = time.perf_counter()
        self.lock = threading.Lock()

    def step(self, n: int = 1) -> None:
        with self.lock:
            self.done += n
            el = time.perf_counter() - self.t0
            eta = max(0.0, el / self.done * (self.total - self.done)) if self.done else 0
            if self.budget_s is not None and self.done >= self.total:
                eta = max(0.0, self.budget_s - el)
            count = f"{self.done}/{self.total}" if self.done <= self.total else f"{self.done}"
            print(f"\rcompare: {self.label} {count} {self.unit}, "
                  f"{el:4.0f} s, ETA {eta:4.0f} s ", end="", file=sys.stderr, flush=True)

    def close(self) -> None:
        print(file=sys.stderr)


#: A worker that prints no progress line for this long is killed (its variants fail). Building a
#: scene (bakes included) and one render take seconds; a hung bpy process would block forever.
STALL_TIMEOUT_S = 600.0
WORKER = (sys.executable, "-m", "perturbed_brdf.jobs.compare_worker")


def run_worker(task: dict, progress: Progress, *, stall_timeout: float = STALL_TIMEOUT_S,
            command: tuple[str, ...] = WORKER) -> dict:
    """Run one worker process; a crash, or no progress for ``stall_timeout`` s, marks its
    unfinished variants as failed (the worker is killed then)."""
    import queue
    tf = Path(task["result"]).with_suffix(".task.json")
    tf.write_text(json.dumps(task))
    p = subprocess.Popen([*command, str(tf)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err_lines: list[str] = []
    lines: queue.Queue = queue.Queue()

    def pump():
        for line in p.stdout:
            lines.put(line)
        lines.put(None)
    threads = [threading.Thread(target=lambda: err_lines.extend(p.stderr), daemon=True),
               threading.Thread(target=pump, daemon=True)]
    for t in threads:
        t.start()
    last, stalled = 0, False
    try:
        while True:
            try:
                line = lines.get(timeout=stall_timeout)
            except queue.Empty:
                stalled = True
                p.kill()
                break
            if line is None:
                break
            if line.startswith("PROGRESS "):
                done = int(line.split()[1])
                progress.step(done - last)
                last = done
    except BaseException:  # Ctrl-C or SIGTERM (Cancelled) while it renders: it ends with us
        p.kill()
        p.wait()
        raise
    try:
        rc = p.wait(timeout=stall_timeout)
    except subprocess.TimeoutExpired:  # output closed but the process hangs (e.g. at exit)
        stalled = True
        p.kill()
        rc = p.wait()
    for t in threads:
        t.join(timeout=5)
    res = Path(task["result"])
    if rc == 0 and res.is_file():
        return json.loads(res.read_text())
    if stalled:
        why = f"worker made no progress for {stall_timeout:g} s and was killed"
    else:
        why = f"worker exited with status {rc}: " + "".join(err_lines[-5:]).strip()[-500:]
    from ..harness.scenes import Variant
    return {x.key: {"status": "error", "error": why} for x in Variant.all(task["exponents"], task["variants"])}


def race_errors(spec, exps, variants, quality: dict) -> dict:
    """What racing needs from the quality renders: per exponent, each variant's RMSE against
    classic and which equal it in 8 bits, keyed as the timing worker keys them (first exponent)."""
    from ..core import imageio
    from ..harness import metrics
    from ..harness.scenes import Variant
    out: dict = {"error": {}, "identical": {}}
    for e in exps:
        ref = quality.get(Variant(e, "classic").key, {})
        if ref.get("status") != "ok":
            continue
        a = imageio.read_image(ref["path"])[0][..., :3]
        err, ident = {}, []
        for v in variants:
            r = quality.get(Variant(e, v["name"]).key, {})
            if v["role"] != "variant" or r.get("status") != "ok":
                continue
            b = imageio.read_image(r["path"])[0][..., :3]
            key = Variant(exps[0], v["name"]).key
            err[key] = metrics.rmse(a, b)
            if metrics.share_8bit_differs(a, b) == 0.0:
                ident.append(key)
        out["error"][f"{e:g}"], out["identical"][f"{e:g}"] = err, ident
    return out


def budget_split(total_s: float, quality: dict, exps: dict) -> dict:
    """The timed phase's budget per scene, in proportion to what a sweep of its variants costs
    (the sum of its rows' quality renders at the first exponent): every scene then gets about as
    many pairs as the others, the slow sphere included. Equal shares where a cost is unknown."""
    cost = {}
    for name, q in quality.items():
        first = f"{exps[name][0]:g}/"
        cost[name] = sum(r.get("render_s", 0.0) for k, r in q.items()
                         if k.startswith(first) and isinstance(r, dict) and not k.endswith("/native"))
    if not cost or min(cost.values()) <= 0:
        return {name: total_s / max(1, len(quality)) for name in quality}
    whole = sum(cost.values())
    return {name: total_s * c / whole for name, c in cost.items()}


#: What ``gpu_probe`` runs in a bpy process: the GPU devices Cycles finds, as JSON.
_PROBE = ("import json, bpy\nfrom perturbed_brdf.blender import runtime\nruntime.setup()\n"
          "print('GPU-DEVICES ' + json.dumps(runtime.gpu_devices()))")


def gpu_probe(timeout: float = 120) -> dict:
    """The GPU devices Blender's Cycles finds on this machine, by type (``runtime.gpu_devices``),
    asked of a bpy process of its own (the command's process imports no bpy)."""
    p = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=timeout)
    line = next((x for x in p.stdout.splitlines() if x.startswith("GPU-DEVICES ")), None)
    return json.loads(line[len("GPU-DEVICES "):]) if line else {}


def quiet_sample(seconds: float = 1.0) -> dict:
    """What other processes use of the machine just before the timed phase (we are idle)."""
    from ..harness import timing
    meter = timing.LoadMeter()
    time.sleep(seconds)
    return meter.stop()


def failed_rows(report: dict) -> list[str]:
    """Every row that did not render (the reference row too), one line each: scene, exponent,
    variant and the last line of its error."""
    out = []
    for s in report["scenes"]:
        for x in s["exponents"]:
            for v in [x["reference"], *x["variants"]]:
                if v["status"] != "ok":
                    why = [ln for ln in str(v.get("error") or "no reason recorded").splitlines() if ln.strip()]
                    out.append(f"{s['name']} {x['label']} {v['name']}: {why[-1].strip() if why else '?'}")
    return out


def finish(report: dict, out: Path, strict: bool, extra: str = "") -> int:
    """The job's last lines (where the report is, which renders failed, whether the machine was
    busy) and its exit status: 0; 1 when a render failed (each named, one line); 3 with
    ``strict`` when the timings were withheld."""
    failed = failed_rows(report)
    print(f"compare: report written to {out}/report.html (+ report.md, results.json, speed_vs_error.png) "
          f"in {report['durations']['total_s']:.0f} s" + (f"; {len(failed)} renders failed" if failed else "") + extra)
    for line in failed:
        print(f"compare: FAILED {line}", file=sys.stderr)
    load = report["timing"]["load"]
    if load["busy"] and report.get("settings", {}).get("timed") is not False:
        print(f"compare: the machine was busy while timing (others used up to "
              f"{100 * load['others_share_max']:.0f} % of the CPUs)"
              + ("; --strict: timings withheld" if strict else "; timings are not ratios of shading cost"),
              file=sys.stderr)
        if strict and not failed:
            return 3
    return 1 if failed else 0
