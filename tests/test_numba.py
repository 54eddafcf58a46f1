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
