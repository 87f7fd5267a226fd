"""Cost per evaluation of each sine approximation in a compiled kernel (C, system compiler).

The C source comes from ``core.codegen``, the emitter that writes the OSL header, from the
same tables as the numpy core (``core.sines``), so the kernel computes exactly the formulas
the report measures. Each method runs over a large
float32 array, several repeats, best taken; two loops are timed:

* ``throughput``: independent elements (what a shader core full of pixels sees);
* ``latency``: each input depends on the previous result (closest to the paper's cycle
  counts of one evaluation).

Compiled with ``-O2 -fno-fast-math -fno-tree-vectorize`` so each evaluation stays a scalar
sequence of the counted operations (no fused or vectorized rewrites).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from ..core import codegen, sines
from .machine import cpu_model

CFLAGS = ["-O2", "-fno-fast-math", "-fno-tree-vectorize", "-std=c11"]


def generate_c(n: int, repeats: int) -> str:
    """The benchmark program's C source: each sine from ``core.codegen`` (the same emitter as
    the OSL header), wrapped as ``m_<name>(c)`` with the core's conditioning min(|c|, 1)."""
    funcs = [codegen.sine_function(m, codegen.C) + f"\nstatic float m_{m.name}(float c) "
             f"{{ return pb_sine_{m.name}(fminf(fabsf(c), 1.0f)); }}" for m in sines.SINE_METHODS]
    body = [
        "#define _POSIX_C_SOURCE 199309L", "#include <math.h>", "#include <stdio.h>", "#include <stdlib.h>", "#include <time.h>",
        "static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t);"
        " return t.tv_sec + 1e-9 * t.tv_nsec; }",
        "volatile float sink;",
    ]
    body += funcs
    body.append(f"#define N {n}\n#define REPEATS {repeats}")
    body.append("typedef float (*fn)(float);")
    body.append("static const char *NAMES[] = {" + ", ".join(f'"{m}"' for m in sines.SINE_NAMES) + "};")
    body.append("static fn FNS[] = {" + ", ".join(f"m_{m}" for m in sines.SINE_NAMES) + "};")
    body.append(r"""
static float *in, *out;
/* One function pointer call per method run, not per element: each kernel is its own loop. */
#define KERNELS(X) """ + " ".join(f"X({m})" for m in sines.SINE_NAMES) + r"""
#define THRU(m) static void thru_##m(void) { for (int i = 0; i < N; i++) out[i] = m_##m(in[i]); }
#define LAT(m) static void lat_##m(void) { float x = in[0]; for (int i = 0; i < N; i++) \
    { float y = m_##m(x); x = in[i] + y * 1e-30f; } sink = x; }
KERNELS(THRU)
KERNELS(LAT)
typedef void (*kern)(void);
#define TP(m) thru_##m,
#define LP(m) lat_##m,
static kern THR[] = { KERNELS(TP) };
static kern LATK[] = { KERNELS(LP) };
int main(int argc, char **argv) {
    if (argc > 1) {  /* check mode: evaluate every method on the floats given on stdin */
        float c;
        while (scanf("%f", &c) == 1) {
            for (int m = 0; m < (int)(sizeof(FNS) / sizeof(FNS[0])); m++)
                printf("%s%.9g", m ? " " : "", FNS[m](c));
            printf("\n");
        }
        return 0;
    }
    in = malloc(sizeof(float) * N); out = malloc(sizeof(float) * N);
    unsigned s = 12345u;
    for (int i = 0; i < N; i++) { s = s * 1664525u + 1013904223u; in[i] = (s >> 8) * (1.0f / 16777216.0f); }
    int M = sizeof(NAMES) / sizeof(NAMES[0]);
    double best_t[32], best_l[32];
    for (int m = 0; m < M; m++) { best_t[m] = 1e30; best_l[m] = 1e30; }
    for (int r = 0; r < REPEATS; r++)          /* interleaved: every method once per round */
        for (int m = 0; m < M; m++) {
            double t0 = now(); THR[m](); double t1 = now(); LATK[m](); double t2 = now();
            if (t1 - t0 < best_t[m]) best_t[m] = t1 - t0;
            if (t2 - t1 < best_l[m]) best_l[m] = t2 - t1;
        }
    double chk = 0; for (int i = 0; i < N; i++) chk += out[i];
    printf("{\"checksum\": %.6f, \"methods\": [", chk);
    for (int m = 0; m < M; m++)
        printf("%s{\"name\": \"%s\", \"ns_throughput\": %.4f, \"ns_latency\": %.4f}", m ? ", " : "",
               NAMES[m], 1e9 * best_t[m] / N, 1e9 * best_l[m] / N);
    printf("]}\n");
    return 0;
}
""")
    return "\n".join(body)




def find_compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")


def compile_kernel(cc: str, folder: Path, n: int = 1 << 22, repeats: int = 7) -> Path:
    """Write and compile the benchmark program into ``folder``; returns the executable."""
    src = folder / "sine_cost.c"
    exe = folder / "sine_cost"
    src.write_text(generate_c(n, repeats))
    build = subprocess.run([cc, *CFLAGS, str(src), "-o", str(exe), "-lm"],
                           capture_output=True, text=True)
    if build.returncode != 0:
        raise RuntimeError(f"compiling the cost kernel failed:\n{build.stderr}")
    return exe


def measure(n: int = 1 << 22, repeats: int = 7) -> dict:
    """Compile and run the kernel; returns ns/eval per method and the ratio to ``exact``.

    Returns ``{"skipped": reason}`` where no C compiler is found.
    """
    cc = find_compiler()
    if not cc:
        return {"skipped": "no C compiler (cc, gcc or clang) on PATH"}
    with tempfile.TemporaryDirectory(prefix="pbrdf-cost-") as tmp:
        exe = compile_kernel(cc, Path(tmp), n, repeats)
        res = json.loads(subprocess.run([str(exe)], check=True, capture_output=True,
                                        text=True).stdout)
        version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    base_t = next(m for m in res["methods"] if m["name"] == "exact")
    for m in res["methods"]:
        m["ratio_throughput_to_exact"] = m["ns_throughput"] / base_t["ns_throughput"]
        m["ratio_latency_to_exact"] = m["ns_latency"] / base_t["ns_latency"]
    return {"cpu": cpu_model(), "compiler": version, "cflags": CFLAGS, "elements": n,
            "repeats": repeats, "statistic": "best of repeats", "methods": res["methods"]}
