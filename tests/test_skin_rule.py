"""The balanced skin (impls/skin.py) against its definition, and numba's kernel against it.

The rule picks the skin of least modelled cost per step, (re + s)^d (2 + b v / s); the
oracle here is a fine grid search of that cost, not the closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from emps_bench.impls.skin import SKIN_COST_DEFAULT, balanced_skin, skin_cost_option


def _cost(s, v, b, re, d):
    return (re + s) ** d * (2.0 + b * v / s)


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("v,b", [(1e-4, 7.0), (2.8e-4, 7.0), (1.4e-3, 7.0), (5e-4, 0.5),
                                 (5e-4, 60.0)])
def test_balanced_skin_is_the_least_modelled_cost(d, v, b):
    re = 2.1 * 0.01
    s = balanced_skin(v, b, re, d)
    grid = np.linspace(1e-6, 3 * re, 200001)
    best = grid[np.argmin(_cost(grid, v, b, re, d))]
    assert s > 0 and abs(s - best) <= 2 * (grid[1] - grid[0]), (s, best)
    # the cost is higher either side
    assert _cost(s, v, b, re, d) < _cost(0.9 * s, v, b, re, d)
    assert _cost(s, v, b, re, d) < _cost(1.1 * s, v, b, re, d)


def test_balanced_skin_grows_with_rate_and_cost_slower_than_linearly():
    re = 0.021
    s1, s4 = balanced_skin(1e-4, 7, re, 3), balanced_skin(4e-4, 7, re, 3)
    assert s1 < s4 < 4 * s1               # a larger step: a larger skin, fewer steps per rebuild
    assert balanced_skin(1e-4, 3, re, 3) < s1 < balanced_skin(1e-4, 30, re, 3)
    assert balanced_skin(0.0, 7, re, 3) == 0.0 and balanced_skin(1e-4, 0.0, re, 3) == 0.0


@pytest.mark.parametrize("bad", [-1.0, 1000.5, float("nan"), float("inf"), True, "7"])
def test_skin_cost_option_rejected(bad):
    with pytest.raises(ValueError, match=r"skin_cost.*allowed numbers 0 to 1000"):
        skin_cost_option({"skin_cost": bad})


def test_skin_cost_option_default():
    assert skin_cost_option({}) == SKIN_COST_DEFAULT
    assert skin_cost_option({"skin_cost": 0}) == 0.0


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("cost", [0.0, 2.0, SKIN_COST_DEFAULT, 50.0])
def test_numba_adapt_skin_follows_the_rule(d, cost):
    """numba's adapt_skin kernel gives the clamped balanced skin (or N x rate at cost 0)."""
    pytest.importorskip("numba")
    from emps_bench.impls.numba import lists as L
    l0, re = 0.01, 0.021
    for dsum, upd in ((1e-4, 2.0), (3e-4, 20.0), (4e-2, 4.0), (1e-9, 40.0)):
        sk = np.zeros(L.N_SK)
        sk[L.SK_DSUM], sk[L.SK_UPD], sk[L.SK_N] = dsum, upd, 16
        sk[L.SK_MIN], sk[L.SK_MAX], sk[L.SK_RE] = 0.05 * l0, 1.0 * l0, re
        sk[L.SK_MARGIN], sk[L.SK_COST], sk[L.SK_DIM] = 1e-5, cost, d
        cf = np.zeros(32)
        ci = np.zeros(16, np.int64)
        L.adapt_skin(cf, ci, sk)
        rate = dsum / (0.5 * upd)
        want = balanced_skin(rate, cost, re, d) if cost > 0 else 16 * rate
        want = min(max(want, 0.05 * l0), l0)
        assert math.isclose(cf[L.F_SKIN], want, rel_tol=1e-12), (dsum, upd)
        assert math.isclose(cf[L.F_RL2], ((re + want) * (1 + 1e-5)) ** 2, rel_tol=1e-12)
        assert sk[L.SK_UPD] == 0.0
