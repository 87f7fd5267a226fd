"""The comparison in EEVEE (software GL here: slow, so on the newest Blender only; the checks
are version-independent): its numbers recomputed from the saved images, the truth's criterion,
the first frames timed apart, and the filter-aware variants equal to their unfiltered forms
where nothing is filtered (Closest)."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from conftest import NEWEST, ROOT, call_in_blender
from perturbed_brdf.core import imageio

pytestmark = pytest.mark.skipif(not NEWEST, reason="EEVEE under software GL is slow: the newest Blender only")

#: The rows the comparison's checks read (classic toksvig renders in EEVEE in the Closest/Linear
#: test below: a row more here was a fifth of the fixture, 2 sweeps of 9)
VARIANTS = ("exact/map cos_dxdy", "exact/map cos_dxdy renormalize")


def _rmse_psnr(a, b):
    d = a.astype(np.float64) - b
    rmse = math.sqrt(float(np.mean(d * d)))
    return rmse, (None if rmse == 0 else 20 * math.log10(1 / rmse))


@pytest.fixture(scope="module")
def eevee(tmp_path_factory):
    """The disk at 64 x 48 (a frame's cost is mostly fixed under software GL: 71 s against 92 s at
    the quick 128 x 96; the map still minified, 6 texels a pixel)."""
    out = tmp_path_factory.mktemp("eevee")
    p = subprocess.run([sys.executable, "-m", "perturbed_brdf.cli", "compare", "--out", str(out), "--quick",
                        "--engine", "eevee", "--scene", "disk", "--methods", "exact", "--sines", "exact",
                        "--variants", *VARIANTS, "--repeats", "1", "--resolution", "64", "48"],
                       capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    return out, json.loads((out / "results.json").read_text())


def test_eevee_numbers_are_recomputed_from_the_saved_images(eevee):
    out, r = eevee
    assert r["settings"]["engine"] == "eevee" and r["settings"]["filters"] and r["settings"]["eevee_shadows"]
    x = r["scenes"][0]["exponents"][0]
    assert [v["name"] for v in x["variants"]] == ["native", *VARIANTS]
    ref = imageio.read_image(out / x["reference"]["render"])[0][..., :3]
    t = x["truth"]
    a, b = (imageio.read_image(out / p)[0][..., :3].astype(np.float64) for p in t["renders"])
    truth = (a + b) / 2
    for v in [x["reference"], *x["variants"]]:
        assert v["status"] == "ok", v
        img = imageio.read_image(out / v["render"])[0][..., :3]
        if v is not x["reference"]:
            rmse, psnr = _rmse_psnr(img, ref)
            assert rmse == pytest.approx(v["rmse"], rel=1e-9) and psnr == pytest.approx(v["psnr_db"], abs=1e-9)
        rmse, psnr = _rmse_psnr(img, truth)
        assert rmse == pytest.approx(v["vs_truth"]["rmse"], rel=1e-9)
        assert psnr == pytest.approx(v["vs_truth"]["psnr_db"], abs=1e-9)
    by = {v["name"]: v for v in x["variants"]}
    # EEVEE mip-maps the minified map: exact without renormalizing is far from EEVEE's classic,
    # renormalized on cos_dxdy (whose filtered offset is the filtered normal) it is classic
    assert x["footprint"]["max_texels_per_pixel"] > 1.5
    assert by["exact/map cos_dxdy"]["psnr_db"] < 35 < 60 < by["exact/map cos_dxdy renormalize"]["psnr_db"]
    assert by["exact/map cos_dxdy renormalize"]["vs_truth"]["rmse"] < by["exact/map cos_dxdy"]["vs_truth"]["rmse"]
    assert x["auto"] == {"exact": "exact/map renormalize"}  # auto: minified in a filtering engine
    assert t["converged"] and t["engine"] == "cycles"
    md = (out / "report.md").read_text()
    assert "EEVEE, node materials" in md and "software GL" in md and "first / next frame s" in md


def test_eevee_first_frames_are_timed_apart_from_the_protocols_sweeps(eevee):
    out, r = eevee
    x = r["scenes"][0]["exponents"][0]
    for v in [x["reference"], *x["variants"]]:
        first, second = v["frames_s"]
        assert first > 0 and second > 0
        assert v["measurements"] and all(m["counts"] == [1, 4, 16] for m in v["measurements"])


def test_with_closest_every_filter_aware_variant_equals_its_unfiltered_form_in_eevee():
    r = call_in_blender("eevee_cases.closest_and_linear", timeout=900)
    assert r["footprint"]["max_texels_per_pixel"] > 1.0  # minified: Linear does filter here
    for name, d in r["closest"].items():
        assert d["mean"] > 0.02, name  # something is lit
        assert d["max_abs"] <= 2e-3, (name, d)  # EEVEE's half-float film
    # power: with Linear (mip-mapped) each differs from its unfiltered form
    for name in ("renormalize", "toksvig", "classic toksvig"):
        assert r["linear"][name]["max_abs"] > 0.05, (name, r["linear"][name])
