"""The node material receives Cycles' shadows (SVM, the shader program of every GPU, run on the
CPU): a box on a relief plane, one lamp of each type (issue 42), measured as the EEVEE shadow
test measures (``shadow_measures``). Two references: Cycles' own Diffuse BSDF + Normal Map for
the node material diffuse only, and the OSL backend (which traces its own shadow rays) for the
node material with a highlight. Runs on every supported Blender (Cycles' bump correction of
a diffuse lobe changed between them)."""
import numpy as np
import pytest

from conftest import call_in_blender
from shadow_measures import judge

KINDS = ("sun", "point", "spot", "area")


def _load(r):
    with np.load(r["npz"]) as z:
        r["renders"] = {k: z[k].mean(axis=-1).astype(np.float64) for k in z.files}
    return r


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    out = tmp_path_factory.mktemp("cycles_shadows")
    return _load(call_in_blender("cycles_shadow_cases.box_on_plane", str(out), KINDS, 96, 16, timeout=900))


@pytest.mark.parametrize("kind", KINDS)
def test_the_diffuse_node_material_is_shadowed_as_cycles_shadows_its_diffuse_bsdf(box, kind):
    m = judge(box, kind, f"{kind}/ours/on", f"{kind}/ref/on")
    assert m["judged_shadow_px"] > 100 and m["judged"] > 0.7 * m["lit"], m  # the shadow is there to judge
    assert m["p99"] <= 0.005 and m["iou"] >= 0.98, m
    assert box["cases"][kind].startswith("Cycles shadows: exact"), box["cases"][kind]


@pytest.mark.parametrize("kind", KINDS)
def test_with_a_highlight_it_is_shadowed_as_the_osl_backend_traces(box, kind):
    m = judge(box, kind, f"{kind}/spec/on", f"{kind}/osl/on", pair="osl")
    assert m["judged_shadow_px"] > 100 and m["judged"] > 0.7 * m["lit"], m
    assert m["p99"] <= 0.005 and m["iou"] >= 0.98, m


@pytest.mark.parametrize("kind", KINDS)
def test_with_the_shadow_off_the_three_agree(box, kind):
    """The lamp's Cast Shadow off: the emission surface, as before, equal to both references."""
    for ours, ref, pair in (("ours", "ref", "ref"), ("spec", "osl", "osl")):
        m = judge(box, kind, f"{kind}/{ours}/off", f"{kind}/{ref}/off", pair=pair)
        assert m["p99"] <= 0.005 and m["ours_shadow_px"] == 0, (ours, m)


def test_without_the_cycles_surface_the_shadow_is_missed(box):
    """The power check: the measures see the missing shadow of the emission surface."""
    m = judge(box, "sun", "sun/ours/stale", "sun/ref/on")
    assert m["iou"] < 0.05 and m["p99"] > 1.0, m
