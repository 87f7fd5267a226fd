"""Every sine approximation against float64 references on dense grids, and the hard inputs.

References here are written independently of the core: numpy's sin(arccos(c)), the paper's
formulas typed in again from its text, plain Heron iterations.
"""
import warnings

import numpy as np
import pytest
from hypothesis import given, strategies as st

from perturbed_brdf.core import sines

G = np.radians(np.linspace(0.0, 90.0, 400_001))
C64 = np.cos(G)


def ref_sin(c):
    c = np.asarray(c, np.float64)
    return np.sin(np.arccos(np.clip(np.abs(c), 0, 1)))


def paper_cubic(c):
    """The paper's four ranges, typed from the text."""
    c = np.asarray(c, np.float64)
    r1 = -0.845 * c**3 + 0.226 * c**2 - 0.145 * c + 1
    r2 = -147.121 * c**3 + 397.543 * c**2 - 360.144 * c + 109.806
    r3 = -103700 * c**3 + 308600 * c**2 - 306200 * c + 101300
    return np.select([c <= 0.89, c <= 0.99, c <= 0.9998], [r1, r2, r3], 0.0)


def heron_plain(s, x0, steps):
    x = np.broadcast_to(np.asarray(x0, np.float64), s.shape).copy()
    for _ in range(steps):
        x = 0.5 * (x + s / x)
    return x


def paper_heron2(c):
    s = 1.0 - np.asarray(c, np.float64) ** 2
    x0 = np.select([s >= 0.5, s >= 0.12, s >= 0.03, s >= 0.003], [1.0, 1 / 2, 1 / 4, 1 / 8], 1 / 32)
    return heron_plain(s, x0, 2)


def test_exact_matches_numpy_everywhere():
    assert np.max(np.abs(sines.sin_from_cos(C64, "exact") - ref_sin(C64))) < 1e-15 * 10


@pytest.mark.parametrize("name", sines.SINE_NAMES)
def test_float32_is_float32_and_close_to_float64(name):
    c32 = C64.astype(np.float32)
    y32 = sines.sin_from_cos(c32, name, np.float32)
    assert y32.dtype == np.float32
    y64 = sines.sin_from_cos(c32.astype(np.float64), name, np.float64)
    # float32 evaluation of the same formula: rounding only, also for the paper's cubic
    # (evaluated about each range's midpoint; printed Horner form was 3e-5 off in float32).
    # Range bounds are float32-rounded, so inputs within 1e-6 of one may switch range.
    table = sines.get(name).table
    keep = np.ones(C64.shape, bool)
    for b in getattr(table, "upper", ()) + getattr(table, "lower", ()):
        t = c32.astype(np.float64)
        x = (1 - t) if getattr(table, "variable", "c") == "u" else t
        if hasattr(table, "lower"):
            x = (1 - t) * (1 + t)
        keep &= np.abs(x - b) > 1e-6
    assert np.max(np.abs(y32 - y64)[keep]) < 2e-6


def test_paper_cubic_is_the_published_polynomials():
    assert np.max(np.abs(sines.sin_from_cos(C64, "cubic") - paper_cubic(C64))) < 1e-9


def test_heron4_closed_form_equals_four_plain_steps():
    s = 1.0 - C64**2
    assert np.max(np.abs(sines.sin_from_cos(C64, "heron4") - heron_plain(s, 0.25, 4))) < 1e-13


def test_heron2_is_table1():
    assert np.max(np.abs(sines.sin_from_cos(C64, "heron2") - paper_heron2(C64))) < 1e-13


def test_lut_is_linear_interpolation_of_256_samples():
    xs = np.linspace(0, 1, 256)
    expect = np.interp(np.abs(C64), xs, np.sqrt(1 - xs**2))
    assert np.max(np.abs(sines.sin_from_cos(C64, "lut") - expect)) < 1e-12


def test_lut_size_is_configurable():
    lut = sines.Lut(1024)
    fine = np.max(np.abs(sines.eval_lut(C64, np.float64, lut) - ref_sin(C64)))
    coarse = np.max(np.abs(sines.sin_from_cos(C64, "lut") - ref_sin(C64)))
    # linear interpolation of sqrt near c = 1: error ~ sqrt(h) / 4, so 4x samples -> 1/2
    assert fine < coarse * 0.6


HL = np.cos(np.radians(np.concatenate([np.linspace(0, sines.HIGHLIGHT_MAX_DEG, 200_001),
                                        np.geomspace(1e-4, 2, 5001)])))


def max_abs(name, c):
    return np.max(np.abs(sines.sin_from_cos(c, name) - ref_sin(c)))


def max_rel(name, c):
    r = ref_sin(c)
    sel = r * r >= 3e-4
    return np.max(np.abs(sines.sin_from_cos(c[sel], name) - r[sel]) / r[sel])


@pytest.mark.parametrize("ours,bound_abs,bound_rel", [
    ("cubic_u", 5e-3, None), ("heron2_tuned", 4e-3, 7.5e-3), ("rsqrt2", 8e-3, 1.3e-2)])
def test_improved_variants_meet_their_design_bounds(ours, bound_abs, bound_rel):
    assert max_abs(ours, HL) < bound_abs
    if bound_rel is not None:
        assert max_rel(ours, C64) < bound_rel


@pytest.mark.parametrize("ours,paper", [("cubic_u", "cubic"), ("heron2_tuned", "heron2"),
                                        ("rsqrt2", "heron4")])
def test_improved_variants_are_pareto_better(ours, paper):
    """No more operations, and a smaller max error over the highlight range."""
    assert sines.get(ours).ops.total <= sines.get(paper).ops.total
    assert max_abs(ours, HL) < max_abs(paper, HL)


def test_division_free_variant_has_no_division_or_sqrt():
    ops = sines.get("rsqrt2").ops
    assert ops.div == 0 and ops.sqrt == 0
    # and its absolute error vanishes at cos g = 1, where Heron's does not
    assert sines.sin_from_cos(1.0, "rsqrt2") == 0.0
    assert sines.sin_from_cos(1.0, "heron2") > 0.0


@pytest.mark.parametrize("name", sines.SINE_NAMES)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_hard_inputs_defined_and_quiet(name, dtype):
    c = np.array([np.nan, np.inf, -np.inf, 1.0000001, -1.0000001, 1.0, -1.0, 0.0, -0.0,
                  1e-40, -0.5, 0.5], dtype=dtype)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with np.errstate(all="raise"):
            y = sines.sin_from_cos(c, name, dtype)
    assert y.dtype == dtype
    assert np.isnan(y[0]) and not np.isnan(y[1:]).any()
    assert np.all(np.isfinite(y[1:]))
    # beyond |c| = 1 behaves as |c| = 1; sin is even in c
    assert y[1] == y[2] == y[3] == y[4] == y[5]
    assert y[11] == y[10] and y[7] == y[8]


@given(st.floats(allow_nan=True, allow_infinity=True, width=32))
def test_any_float32_input(c):
    for name in sines.SINE_NAMES:
        y = sines.sin_from_cos(np.float32(c), name, np.float32)
        if np.isnan(c):
            assert np.isnan(y)
        else:
            assert np.isfinite(y) and -1e-6 <= y <= 1.8  # the paper's cubic overshoots to 1.71
            assert y == sines.sin_from_cos(np.float32(-c), name, np.float32)


@given(st.floats(min_value=0.0, max_value=1.0))
def test_exact_method_accuracy_property(c):
    assert abs(sines.sin_from_cos(c, "exact") - np.sqrt(1 - c * c)) < 1e-15 + 1e-8 * np.sqrt(max(1 - c, 0))


def test_unknown_method_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown sine method 'sqrt'"):
        sines.get("sqrt")


def test_ops_recorded_for_every_method():
    for m in sines.SINE_METHODS:
        assert m.ops.total > 0 and m.ops.cost() >= m.ops.total * 0 + 1
    assert sines.get("exact").ops.sqrt == 1
    assert all(sines.get(n).ops.div == 1 for n in ("heron4", "heron2", "heron2_tuned"))


def test_the_node_forms_one_minus_square_is_within_a_few_ulps_of_the_exact_one_everywhere():
    """The node trees' exact sine (``node_sines.one_minus_square``, two Math nodes: (1 - c) c +
    (1 - c), float32, rounded after the product and the sum or fused) against 1 - c^2 in float64
    for every c in [-1, 1], with no |c| and no min(|c|, 1) first: within 1e-7 everywhere and two
    float32 ulps of the result for c >= 0 (where a lobe can be lit), near c = 1 too. Its power:
    1 - c * c in float32 fails the relative bound near c = 1."""
    c64 = np.concatenate([np.linspace(-1.0, 1.0, 400_001), 1.0 - np.logspace(-7.5, -1, 2000),
                          -1.0 + np.logspace(-7.5, -1, 2000)])
    c = c64.astype(np.float32)
    exact = 1.0 - c.astype(np.float64) ** 2
    lit = (c >= 0) & (exact > 0)
    d = np.float32(1.0) - c
    bound = 2 * np.finfo(np.float32).eps
    for form in ((d * c + d).astype(np.float32),  # two roundings
                 (d.astype(np.float64) * c + d).astype(np.float32)):  # fused multiply-add
        err = np.abs(form.astype(np.float64) - exact)
        assert err.max() < 1e-7 and (err[lit] / exact[lit]).max() <= bound
    naive = np.abs((np.float32(1.0) - c * c).astype(np.float64) - exact)
    assert (naive[lit] / exact[lit]).max() > 10 * bound
