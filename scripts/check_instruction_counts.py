"""The instruction count against the whole-process count it replaced, on bench-osl's plane.

    .venv/bin/python scripts/check_instruction_counts.py   (about 2 minutes, two processes at a time)

``harness.instructions`` counts the LOW and HIGH renders alone inside one process under callgrind
(start-up uninstrumented, persistent data, client requests; here one row a process). The
independent count here is the old one: two fresh processes under ``valgrind --tool=cachegrind``,
each rendering once at LOW or at HIGH samples with no client request, their whole-process totals
differenced. Prints both per pixel sample for an SVM row and an OSL row, and their relative
difference.
"""
import json
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from perturbed_brdf.core import brdf
from perturbed_brdf.harness import instructions
from perturbed_brdf.jobs import bench_osl

ROWS = {"svm exact/map": ("exact/map exr svm", None), "osl exact/map n=20": ("exact/map exr", 20.0)}
#: The old counted process: the row rendered once, at the task's samples, nothing else.
ONCE = """
import json, sys, tempfile
from pathlib import Path
from perturbed_brdf.blender import runtime  # noqa: F401 - bpy's paths first
import bpy
from perturbed_brdf.jobs import bench_osl as b
t = json.loads(Path(sys.argv[1]).read_text())
(name, exponent), = t["rows"]
v = {x.name: x for x in b.variants(t["methods"], t["sines"], t["formats"], 0, t["svm"], False)}[name]
scene, mesh = b.bench_scene(size=t["size"], samples=t["samples"], threads=1, osl=v.backend == "osl")
with tempfile.TemporaryDirectory() as tmp:
    images = b.load_maps(b.make_maps(Path(tmp), t["map_size"], [v.format or t["formats"][0]]))
    mesh.materials.append(b.material_for(v, images, exponent or b.EXPONENT))
    mesh.materials[0].cycles.emission_sampling = "NONE"  # as the counted process has it: no lamp
    bpy.ops.render.render()
"""


def _task(name, exponent):
    return bench_osl.count_task([(name, exponent)], size=instructions.SIZE, map_size=64, methods=list(brdf.METHODS),
                                sines=["exact"], formats=["exr"], svm=True)


def _whole(task: dict, samples: int, work: Path) -> int:
    f = work / f"{abs(hash((*task['rows'][0], samples)))}.json"
    f.write_text(json.dumps(dict(task, samples=samples)))
    out = work / f"{f.stem}.cg"
    subprocess.run(["valgrind", "--tool=cachegrind", "--cache-sim=no", f"--cachegrind-out-file={out}",
                    sys.executable, "-c", ONCE, str(f)], check=True, capture_output=True)
    return instructions.total(out)


def main() -> int:
    lo, hi = instructions.LOW, instructions.HIGH
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        new = {k: by[k] for k, by in instructions.many_variants(
            {k: _task(*v) for k, v in ROWS.items()}, {k: [k] for k in ROWS}, bench_osl.COUNT_COMMAND, work=work).items()}
        runs = [(k, n) for k in ROWS for n in (lo, hi)]
        with ThreadPoolExecutor(2) as ex:
            totals = dict(zip(runs, ex.map(lambda r: _whole(_task(*ROWS[r[0]]), r[1], work), runs)))
    for k in ROWS:
        old = (totals[k, hi] - totals[k, lo]) / ((hi - lo) * instructions.SIZE ** 2)
        ps = new[k].get("per_sample")
        print(f"{k}: in-process {ps:.1f}, whole-process {old:.1f} instructions a sample "
              f"({100 * (ps - old) / old:+.2f} %)" if ps else f"{k}: {new[k]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
