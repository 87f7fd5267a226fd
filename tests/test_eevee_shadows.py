"""The node material receives EEVEE's shadows: a box on a relief plane, one lamp of each type,
against EEVEE's own Diffuse BSDF + Normal Map on the same map (issue 31). Runs on every
supported Blender (EEVEE's shadows changed between them); 96 px, 8 samples: 19 EEVEE frames in
one process, under a minute under software GL. The figures in docs/eevee_shadows.md are at 16
samples; at 8 every measure here is the same to within 0.03 % p99 and IoU 1.0 on 5.0.1, 4.5.17
and 4.2.23, and 5.0's frames cost a third less (4.2's are its shader compilation's).

The test's own measures: the plane's pixels the lamp lights (the box's footprint left out, from
its geometry), less the reference's penumbra (where its visibility, shadowed over unshadowed, changes by
more than 0.1 within a pixel's 3x3 neighbours) with a 2-pixel border; error relative to the
reference, floored at 5 % of the median lit value; a pixel is in shadow below half its
unshadowed value."""
import numpy as np
import pytest

from conftest import call_in_blender
from shadow_measures import judge as _judge

KINDS = ("sun", "point", "spot", "area")
SAMPLES = 8  # EEVEE's anti-aliasing samples (see the docstring)


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    out = tmp_path_factory.mktemp("eevee_shadows")
    r = call_in_blender("eevee_shadow_cases.box_on_plane", str(out), KINDS, 96, 0.1, False, SAMPLES, timeout=900)
    with np.load(r["npz"]) as z:
        r["renders"] = {k: z[k].mean(axis=-1).astype(np.float64) for k in z.files}
    return r


@pytest.mark.parametrize("kind", KINDS)
def test_the_node_material_is_shadowed_as_eevee_shadows_its_diffuse_bsdf(box, kind):
    m = _judge(box, kind, f"{kind}/ours/on", f"{kind}/ref/on")
    assert m["judged_shadow_px"] > 100 and m["judged"] > 0.7 * m["lit"], m  # the shadow is there to judge
    assert m["p99"] <= 0.01 and m["iou"] >= 0.95, m
    assert box["cases"][kind].startswith("EEVEE shadows: exact"), box["cases"][kind]


@pytest.mark.parametrize("kind", KINDS)
def test_with_the_shadow_off_the_two_still_agree(box, kind):
    m = _judge(box, kind, f"{kind}/ours/off", f"{kind}/ref/off")
    assert m["p99"] <= 0.01 and m["ours_shadow_px"] == 0, m  # the control: no shadow where none is cast


def test_the_casters_cast_shadow_is_followed(box):
    """The box's Cast Shadow off: EEVEE casts no shadow for its own material, nor for ours."""
    m = _judge(box, "sun", "sun/ours/uncast", "sun/ref/uncast")
    assert m["p99"] <= 0.01 and m["ours_shadow_px"] == 0 and m["shadow_px"] == 0, m


def test_without_the_eevee_branch_the_shadow_is_missed(box):
    """The power check: the measures see a missing shadow."""
    m = _judge(box, "sun", "sun/ours/stripped", "sun/ref/on")
    assert m["iou"] < 0.05 and m["p99"] > 1.0, m
