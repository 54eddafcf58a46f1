"""Agreement with the python reference (spec section 5), for every implementation."""

import numpy as np
import pytest
from conftest import require, threads_for

from emps_bench.harness.case.case import load_case
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.case.scene import build_scene
from emps_bench.harness.run.check import check
from emps_bench.harness.run.drive import states_at


def _run(name, case, steps):
    require(name)
    return states_at(name, derive_params(case), build_scene(case).initial_state(), [steps],
                     threads=threads_for(name))[0][steps]


@pytest.fixture(scope="module")
def python_2d():
    case = load_case("dam_break_2d")
    return case, {1: _run("python", case, 1), 100: _run("python", case, 100)}


@pytest.mark.parametrize("steps,tol", [(1, 1e-12), (100, 1e-9)])
def test_dam_break_2d_positions(other_impl, python_2d, steps, tol):
    case, ref = python_2d
    got = _run(other_impl, case, steps)
    assert np.array_equal(got.types, ref[steps].types)
    assert np.abs(got.pos - ref[steps].pos).max() < tol


def test_dam_break_3d_two_steps(other_impl):
    case = load_case("dam_break_3d")
    ref = _run("python", case, 2)
    got = _run(other_impl, case, 2)
    assert np.array_equal(got.types, ref.types)
    assert np.abs(got.pos - ref.pos).max() < 1e-9


def test_check_command_detects_disagreement(monkeypatch):
    """The check machinery must fail when an implementation is wrong."""
    from emps_bench import impls
    from emps_bench.impls.python.solver import PythonSolver

    class Broken(PythonSolver):
        def pressure(self):
            super().pressure()
            self.p = [x * 1.001 for x in self.p]

    spec = impls.ImplSpec("python-broken", "python", "deliberately wrong", slow=True)
    monkeypatch.setitem(impls.REGISTRY, "python-broken", spec)
    monkeypatch.setitem(impls._AVAIL, "python-broken", (True, None, Broken))
    res = check(load_case("dam_break_2d"), ["python", "python-broken"], 20)
    assert not res.ok
    assert res.rows[0]["max_dx"] > 1e-9
