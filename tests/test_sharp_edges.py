"""Exact on a map with sharp edges read as artists read it (issue: Linear, Cubic and mip-mapped
reads of a sharp normal map part the exact method from classic on glossy materials). A
checkerboard of two tilts 20 degrees apart at 8x magnification and 8x minification, Cycles SVM
and EEVEE: Auto's Filtered choice (the map's neighbours judged) stays within 2 display levels of
classic at the 99th percentile; the choice made without them was more than 10 off."""
import pytest

from conftest import call_in_blender


@pytest.mark.parametrize("case", ["magnified", "minified"])
def test_auto_keeps_a_sharp_map_within_two_levels_of_classic_in_svm_and_eevee(case):
    r = call_in_blender("sharp_edge_cases.renders", case, ["svm", "eevee"])
    texels = r["footprint"]["max_texels_per_pixel"]
    assert (texels <= 1 / 7.9) if case == "magnified" else (texels >= 7.9), r["footprint"]
    assert r["neighbours"]["max_deg"] == pytest.approx(20.0, abs=1e-3), r["neighbours"]
    assert r["auto"] == "renormalize", r
    for engine in ("svm", "eevee"):
        e = r[engine]
        assert e["span"] > 50, e  # highlights on some cells and not on the others
        assert e["auto"]["levels_p99"] <= 2 and e["auto"]["share_over_1_level"] <= 0.01, (engine, e)
        if case == "magnified":  # the power: unjudged, a magnified map was taken as smooth
            assert r["unjudged"] == "none" and e["unjudged"]["levels_p99"] > 10, (engine, e)
