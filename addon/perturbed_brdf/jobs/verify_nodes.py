"""``perturbed-brdf verify-nodes``: the node-group material (Cycles SVM) against the OSL shader.

The same test patterns and cases as ``verify-osl``; every pixel of the node render is compared
with the OSL render of the same case (and, for the record, with the core). Tolerance per
exponent n: ``1e-3 + n * 2e-7``. Then EEVEE against Cycles SVM on the example relief, and the
GPU devices Cycles sees (a GPU check runs only where there is one).
"""
from __future__ import annotations

import argparse

from . import refusal
from . import verify_osl

EPILOG = """\
Writes DIR/verify_nodes.json and DIR/verify_nodes.md. Exit status 0 when every case is within
tolerance with no NaN (and EEVEE within its tolerance), 1 otherwise, 2 on errors.
"""
TOL_ABS, TOL_PER_N = 1e-3, 2e-7
#: EEVEE vs Cycles SVM with Closest textures: EEVEE's film is half float (2^-11 relative).
EEVEE_MAX_ABS = 4e-3


def add_arguments(p: argparse.ArgumentParser) -> None:
    verify_osl.add_arguments(p, out="out/verify-nodes")
    p.add_argument("--no-eevee", action="store_true", help="skip the EEVEE check (software GL is slow)")
    p.add_argument("--generic", action="store_true",
                   help="check the switchable Perturbed BRDF group instead of the trees built per case")


def run(args: argparse.Namespace) -> int:
    out = refusal.writable_folder(args.out)
    try:
        report = verify_osl.verify(out, backend="nodes_generic" if args.generic else "nodes", methods=args.methods, sines=args.sines,
                                   exponents=args.exponents, views=args.views, quick=args.quick,
                                   stem="verify_nodes", tol_abs=TOL_ABS, tol_per_n=TOL_PER_N,
                                   extra=lambda: extra(not args.no_eevee))
    except (RuntimeError, ValueError) as e:  # a render failed part-way
        raise refusal.Failed(str(e)) from None
    bad = [c for c in report["cases"] if not c["pass"]]
    ee = report.get("eevee") or {}
    print(f"verify-nodes: {len(report['cases']) - len(bad)}/{len(report['cases'])} cases within tolerance, "
          f"max abs error {report['max_abs_error']:.3g} (vs OSL); wrote {out}/verify_nodes.json, .md")
    if "closest" in ee:
        print(f"  EEVEE vs Cycles SVM: max {ee['closest']['max_abs']:.3g} (Closest), "
              f"p99 {ee['linear']['p99_abs']:.3g} (Linear)")
    return 1 if bad or ee.get("pass") is False else 0


def extra(with_eevee: bool) -> dict:
    """The EEVEE and GPU parts (run after the pattern cases, in the same process)."""
    from ..harness import engine_check
    out: dict = {"unexpressible_sines": [],
                 "notes": ["every sine of the core has a node form; the LUT is a 257 x 1 float image "
                           "read with Closest interpolation",
                           "the bitangent sign comes from a Normal Map node (nodes have no derivatives)"]}
    if with_eevee:
        try:
            ee = engine_check.eevee_vs_cycles()
            ee["tolerance_max_abs_closest"] = EEVEE_MAX_ABS
            ee["pass"] = ee["closest"]["max_abs"] <= EEVEE_MAX_ABS and ee["closest"]["nan"] == 0
        except RuntimeError as e:
            ee = {"error": str(e), "pass": False}
        out["eevee"] = ee
    gpus = engine_check.gpu_devices()
    out["gpu"] = {"devices": gpus, "checked": False,
                  "note": "no Cycles GPU device in this process" if not gpus else
                  "GPU devices found; run the GPU check script on that machine"}
    return out
