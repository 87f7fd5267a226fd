"""The sine report: its claims against values measured independently beforehand,
its files, and the compiled cost kernel against the numpy core."""
import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import NEWEST
from perturbed_brdf.core import accuracy, sines
from perturbed_brdf.reports import sine_cost

pytestmark = pytest.mark.skipif(not NEWEST, reason="the sine report is numpy and a C compiler, never Blender: "
                                                   "the newest Blender only")

# Measured from the published formulas by a separate float64 computation before this code
# was written (the project's design notes, section 2; they are not part of the repository).
DESIGN = {"cubic_r1": 0.01543, "cubic_r2": 0.0206, "cubic_r3": 0.713,
          "heron4_s_gt_0.002": 0.0061, "heron2_s_gt_0.005": 0.0119, "heron2_s_0.0003_0.005": 0.0477}
PAPER = {"cubic_r1": 0.0154, "cubic_r2": 0.017, "cubic_r3": 0.013,
         "heron4_s_gt_0.002": 0.0022, "heron2_s_gt_0.005": 0.002, "heron2_s_0.0003_0.005": 0.013}


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("sine")
    # half the report's grid (the CLI's default): every claim within 0.2 % of the full grid's
    proc = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "sine-report", "--out",
                           str(out), "--no-cost", "--grid", "1000001"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return out, json.loads((out / "sine_report.json").read_text())


def test_writes_all_four_files(report):
    out, _ = report
    for name in ("sine_report.md", "sine_report.json", "sine_error.png", "radiance_error.png"):
        assert (out / name).stat().st_size > 1000, name
    assert (out / "sine_error.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*")), "no temporary files left behind"


def test_claims_match_design_to_three_digits(report):
    _, r = report
    got = {c["id"]: c for c in r["claims"]}
    assert set(got) == set(DESIGN)
    for cid, value in DESIGN.items():
        # Heron-4's relative error falls steeply just above S = 0.002 (0.6157 % at the bound,
        # 0.6125 % at S = 0.0020033): DESIGN's two-digit 0.61 % is a coarser grid's value.
        tol = 0.02 if cid == "heron4_s_gt_0.002" else 0.002
        assert float(f"{got[cid]['measured']:.3g}") == pytest.approx(value, rel=tol), cid
        assert got[cid]["paper"] == PAPER[cid]
        assert got[cid]["reproduced"] == (got[cid]["measured"] <= PAPER[cid] * 1.01)
    assert [c["id"] for c in r["claims"] if c["reproduced"]] == ["cubic_r1"]


def _independent(cid):
    """The same claims on a grid of our own, references from np.sin(np.arccos)."""
    x = {"cubic_r1": np.linspace(0, 0.89, 300001), "cubic_r2": np.linspace(0.89, 0.99, 300001)[1:],
         "cubic_r3": np.linspace(0.99, 0.9998, 300001)[1:]}
    # geometric in S: the worst errors sit at the small-S end of each range
    s = {"heron4_s_gt_0.002": np.geomspace(0.002, 1, 300001)[1:],
         "heron2_s_gt_0.005": np.geomspace(0.005, 1, 300001)[1:],
         "heron2_s_0.0003_0.005": np.geomspace(0.0003, 0.005, 300001)}
    c = x[cid] if cid in x else np.sqrt(1 - s[cid])
    method = cid.split("_")[0]
    ref = np.sin(np.arccos(c))
    err = np.abs(sines.sin_from_cos(c, method) - ref)
    return err.max() if cid == "cubic_r3" else (err / ref).max()


def test_claims_match_an_independent_computation(report):
    _, r = report
    for c in r["claims"]:
        assert c["measured"] == pytest.approx(_independent(c["id"]), rel=2e-3), c["id"]


def test_method_table(report):
    _, r = report
    names = [m["name"] for m in r["methods"]]
    assert names == list(sines.SINE_NAMES)
    for m in r["methods"]:
        assert {"name", "ops", "max_rel_error", "max_abs_error"} <= set(m)
        assert m["ops"]["total"] == sines.get(m["name"]).ops.total
    hl = {m["name"]: m["max_abs_error_highlight"] for m in r["methods"]}
    assert hl["cubic"] == pytest.approx(0.713, rel=0.01)  # range 3 lies inside the highlight
    assert r["ours_dominate"]["cubic_u"] and r["ours_dominate"]["heron2_tuned"]
    assert r["heron4_closed_form_vs_iterations_max_abs"] < 1e-13


def test_markdown_lists_every_claim(report):
    out, r = report
    md = (out / "sine_report.md").read_text()
    for c in r["claims"]:
        assert f"`{c['id']}`" in md


@pytest.mark.skipif(sine_cost.find_compiler() is None, reason="no C compiler on this machine")
def test_compiled_kernels_compute_the_core_formulas(tmp_path):
    exe = sine_cost.compile_kernel(sine_cost.find_compiler(), tmp_path, 1000, 1)
    c = np.concatenate([np.cos(np.radians(np.linspace(0, 90, 2001))), [0.0, 1.0, 0.99999]])
    c32 = c.astype(np.float32)
    proc = subprocess.run([str(exe), "check"], input="\n".join(f"{v:.9g}" for v in c32),
                          capture_output=True, text=True, check=True)
    got = np.array([[float(v) for v in line.split()] for line in proc.stdout.splitlines()])
    assert got.shape == (c.size, len(sines.SINE_NAMES))
    for j, name in enumerate(sines.SINE_NAMES):
        expect = sines.sin_from_cos(c32, name, np.float32).astype(np.float64)
        # one emitter writes the OSL and this C: the same operations as the core, to rounding
        assert np.max(np.abs(got[:, j] - expect)) < 2e-6, name


def test_cost_benchmark_runs_and_reports_ratios():
    if sine_cost.find_compiler() is None:
        assert "skipped" in sine_cost.measure()
        return
    res = sine_cost.measure(n=1 << 14, repeats=2)
    assert res["cpu"] and [m["name"] for m in res["methods"]] == list(sines.SINE_NAMES)
    for m in res["methods"]:
        assert m["ns_throughput"] > 0 and m["ns_latency"] > 0
    assert next(m for m in res["methods"] if m["name"] == "exact")["ratio_throughput_to_exact"] == 1.0


def test_auto_choice_respects_the_budget():
    for n in (5, 100, 1000):
        name, why = accuracy.auto_sine(n)
        assert name in sines.SINE_NAMES
        chosen = next(r for r in why["candidates"] if r["sine"] == name)
        assert chosen["worst_error"] <= why["budget"]
        cheaper = [r for r in why["candidates"] if r["cost"] < chosen["cost"]]
        assert all(r["worst_error"] > why["budget"] for r in cheaper)
    # a loose budget admits a cheap approximation at a low exponent
    name, _ = accuracy.auto_sine(5, budget=0.05, candidates=("heron2_tuned", "heron4", "exact"))
    assert name in ("heron2_tuned", "exact")


def test_a_grid_too_coarse_for_maximum_errors_is_refused(tmp_path):
    p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "sine-report", "--out", str(tmp_path / "x"),
                        "--no-cost", "--grid", "100"], capture_output=True, text=True)
    assert p.returncode == 2 and "too coarse" in p.stderr and not (tmp_path / "x").exists()
