"""Numba-specific tests (the generic contract and what every implementation declaring a
skin, phases, cells_per_re or options must do are in tests/test_contract.py): the JIT cache
in info(), list-stride growth, and the solver's own option guards (bad values refused by
the solver itself, built without the harness's schema check)."""

import numpy as np
import pytest

pytest.importorskip("numba")

from emps_bench import impls  # noqa: E402
from emps_bench.harness.run.drive import states_at  # noqa: E402
from emps_bench.impls.base import Options  # noqa: E402


def test_info_reports_the_jit_cache(case2d):
    p, s = case2d
    _, _, info = states_at("numba", p, s, [1])
    assert info["cache_warm"] in (True, False) and info["prepare_s"] > 0


def test_neighbour_list_grows(case2d, ref2d, monkeypatch):
    """A list stride too small for the neighbourhood (2 slots) is grown, the step redone,
    and the result is unchanged."""
    import emps_bench.impls.numba.solver as ns
    monkeypatch.setitem(ns.CAP0, 2, 2)
    p, s = case2d
    st, _, info = states_at("numba", p, s, [20], "f64", 2)
    assert info["neighbour_list_grown"] >= 1 and info["neighbour_list_stride"] > 2
    assert np.abs(st[20].pos - ref2d[20].pos).max() < 1e-10


# The solver's own guards: built without the Driver on purpose (the Driver checks the
# registry's schema first, with its own message: test_contract.py), so what is tested is
# that numba refuses a bad value handed to it directly.

@pytest.mark.parametrize("bad", [0, 5, 1.5, "2", True])
def test_cells_per_re_rejected(bad, case2d):
    p, _ = case2d
    with pytest.raises(ValueError, match=r"cells_per_re.*allowed integers 1 to 4"):
        impls.solver_class("numba")(p, Options(extra={"cells_per_re": bad}))


@pytest.mark.parametrize("bad", [-0.1, 2.5, float("nan"), float("inf"), "0.1", True, None])
def test_skin_rejected(bad, case2d):
    p, _ = case2d
    with pytest.raises(ValueError, match=r"options\.extra\.skin = .*allowed numbers 0 to 2"):
        impls.solver_class("numba")(p, Options(extra={"skin": bad}))


# --- the adaptive skin and the rebuild rule -------------------------------------------------

def test_adaptive_skin_gives_the_states_of_skin0_at_dt_5e4():
    from tests.skin_checks import check_adaptive_skin_gives_the_states_of_skin0
    check_adaptive_skin_gives_the_states_of_skin0("numba")


@pytest.mark.parametrize("moves,rebuild", [((0.6, 0.3, 0.0), False), ((0.6, 0.5, 0.0), True),
                                           ((0.6, 0.0, 0.0), False), ((0.6, 0.6, 0.6), True),
                                           ((0.45, 0.45, 0.45), False)])
def test_rebuild_rule_adds_the_two_largest_displacements(moves, rebuild):
    """d1 + d2 > skin, d1 >= d2 the two largest displacements (of two particles): one
    particle at 0.6 of the skin does not trigger (twice the largest would), two do."""
    from emps_bench.impls.numba.common import (F_DT, F_DT2, F_MAXX, F_MAXY, F_MAXZ, F_MINX,
                                               F_MINY, F_MINZ, F_ZERO, N_CF, N_CI)
    from emps_bench.impls.numba.kernels import move
    from emps_bench.impls.numba.lists import F_SKIN, I_ALWAYS, N_SK, SK_DSUM, SK_UPD
    n, skin = len(moves), 1e-3
    cf = np.zeros(N_CF + 2)
    cf[F_DT], cf[F_DT2], cf[F_ZERO], cf[F_SKIN] = 1e-4, 1e-8, 0.0, skin
    cf[[F_MINX, F_MINY, F_MINZ]], cf[[F_MAXX, F_MAXY, F_MAXZ]] = -1.0, 1.0
    ci = np.zeros(N_CI + 2, np.int64)
    ci[I_ALWAYS] = 0
    Xb = np.zeros((n, 3))
    X = Xb.copy()
    X[:, 0] = np.array(moves) * skin
    sk = np.zeros(N_SK)
    z3 = np.zeros((n, 3))
    for T in (1, 2):
        got = move(X.copy(), z3.copy(), np.zeros(n), z3.copy(), Xb, np.zeros(n, np.int8), cf,
                   ci, 0, n, np.zeros((T, 3)), True, sk)
        assert bool(got) == rebuild, T
        top = sorted(moves, reverse=True)
        assert sk[SK_DSUM] == pytest.approx((top[0] + top[1]) * skin)
    assert sk[SK_UPD] == 2


@pytest.mark.parametrize("bad", [-1, 10001, 1.5, "16", True])
def test_skin_steps_rejected(bad, case2d):
    p, _ = case2d
    with pytest.raises(ValueError, match=r"skin_steps.*allowed integers 0 to 10000"):
        impls.solver_class("numba")(p, Options(extra={"skin_steps": bad}))
