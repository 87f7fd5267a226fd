"""The node material receives Cycles' shadows (SVM, the shader program of every GPU, run on the
CPU): a box on a relief plane, one lamp of each type (issue 42), measured as the EEVEE shadow
test measures (``shadow_measures``). Two references: Cycles' own Diffuse BSDF + Normal Map for
the node material diffuse only, and the OSL backend (which traces its own shadow rays) for the
node material with a highlight. Runs on every supported Blender (Cycles' bump correction of
a diffuse lobe changed between them); the penumbrae, the re-wired group and the Khronos model on the
newest only (what they check does not depend on the version)."""
import numpy as np
import pytest

from conftest import NEWEST, call_in_blender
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


@pytest.mark.skipif(not NEWEST, reason="Cycles' own soft shadows, version-independent: the newest Blender only")
def test_soft_lamps_give_penumbrae_where_the_osl_backend_puts_its_shadow(tmp_path):
    """A sun of 5 degrees and a point lamp of radius 0.2 m: Cycles samples the lamp's shape for
    the node material; the OSL backend traces one ray to the lamp's centre. Their shadows, at
    half the unshadowed light, still coincide."""
    r = _load(call_in_blender("cycles_shadow_cases.soft", str(tmp_path), 96, 64, timeout=900))
    for kind in ("sun", "point"):
        m = judge(r, kind, f"{kind}/spec/on", f"{kind}/osl/on", pair="osl")
        assert m["shadow_px"] > 100 and m["iou"] >= 0.95, (kind, m)


@pytest.mark.skipif(not NEWEST, reason="the re-wiring's logic, version-independent: the newest Blender only")
def test_a_group_built_before_the_cycles_surface_is_rebuilt_when_re_wired(tmp_path):
    r = call_in_blender("cycles_shadow_cases.rebuilt", str(tmp_path))
    assert r["has_output"] and r["case"].startswith("Cycles shadows: exact"), r


@pytest.mark.skipif(not NEWEST, reason="a converted asset on the shadowed surface, version-independent once the "
                                       "box test has passed on each Blender: the newest only")
def test_a_converted_khronos_model_is_shadowed_as_the_osl_backend_shadows_it(tmp_path):
    """NormalTangentTest converted to each backend, its sun casting shadows on the model itself:
    the node material in Cycles SVM against the OSL backend's traced shadows."""
    got = {}
    for backend in ("nodes", "osl"):
        r = call_in_blender("cycles_shadow_cases.khronos", str(tmp_path), backend, timeout=900)
        with np.load(r["npz"]) as z:
            got[backend] = {k: z[k].mean(axis=-1).astype(np.float64) for k in z.files}
        got[backend]["case"] = r["case"]
    assert got["nodes"]["case"].startswith("Cycles shadows: 2 lamps") and "OSL" in got["osl"]["case"], got
    on, off = got["osl"]["on"], got["osl"]["off"]
    lit = off > 0.02 * np.percentile(off, 99)
    shadowed = lit & (on < 0.5 * off)
    assert shadowed.sum() > 30, shadowed.sum()  # the sun's shadow is there to judge
    for state in ("on", "off"):
        ours, ref = got["nodes"][state], got["osl"][state]
        rel = np.abs(ours - ref) / np.maximum(ref, 0.05 * np.median(ref[lit]))
        assert np.percentile(rel[lit], 99) <= 0.01, (state, np.percentile(rel[lit], 99))
    # the power check: the shadow the node material receives is the one the OSL backend traces
    assert (got["nodes"]["on"] < 0.5 * got["nodes"]["off"])[shadowed].mean() > 0.9


@pytest.mark.skipif(not NEWEST, reason="the wiring's refusal, version-independent: the newest Blender only")
def test_a_light_linked_lamp_is_refused_in_one_line_and_nothing_changes(tmp_path):
    """Light linking lets a lamp light some objects only; the material would count its light on
    every object it is wired to. Until the wiring follows it, Wire Lights refuses such a lamp."""
    r = call_in_blender("cycles_shadow_cases.light_linked", str(tmp_path))
    assert r["linked"] and not r["sun_linked"], r
    assert "point" in r["error"] and "light linking" in r["error"] and "\n" not in r["error"], r
    assert r["unchanged"], r
