"""The auto choice of sine (accuracy.auto_sine): its worst-error search prunes the (g, dg) grid
with a proven bound, so Create Material answers on a click; the answer must stay the one the
whole grid gives, bit for bit, over every exponent the panel allows."""
import numpy as np
import pytest

from perturbed_brdf.core import accuracy, contract, sines

LO, HI = contract.LIMITS["exponent"]
EXPONENTS = sorted({float(LO), 1.5, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0, 5000.0,
                    float(HI), *np.round(np.geomspace(LO, HI, 7, endpoint=False)[1:] * 1.37, 3)})
BUDGETS = (0.5 / 255, 2 / 255, 0.05)


@pytest.mark.parametrize("n", EXPONENTS)
def test_the_pruned_search_equals_the_whole_grid(n):
    names = tuple(sines.SINE_NAMES)
    full = accuracy.worst_errors_full_grid(names, n)
    assert accuracy._worst_errors(names, n, 30.0) == full  # the same floats, not merely close
    for budget in BUDGETS:  # and so the same choice, chosen here from the whole grid's errors
        name, why = accuracy.auto_sine(n, budget)
        ok = [(sines.get(s).ops.cost(), e, s) for s, e in zip(names, full) if e <= budget or s == "exact"]
        assert name == min(ok)[2]
        assert [c["worst_error"] for c in why["candidates"]] == list(full)


def test_the_search_has_something_to_find():
    # the approximations' errors are real and differ (a search that skipped everything would say 0)
    full = accuracy.worst_errors_full_grid(("exact", "cubic", "heron2"), 50.0)
    assert full[0] == 0.0 and full[1] > 1e-4 and full[2] > 1e-6 and full[1] != full[2]
