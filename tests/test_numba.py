"""Numba-specific tests (issue 4): agreement with the python reference, state
untouched by prepare(), float32, phase timing, cache reporting, and numba-cuda
unavailable (with the reason) on a machine without a GPU."""

import numpy as np
import pytest

pytest.importorskip("numba")

import impls  # noqa: E402
from harness.case import load_case  # noqa: E402
from harness.params import derive_params  # noqa: E402
from harness.scene import build_scene  # noqa: E402
from impls.base import Options, State, Unavailable  # noqa: E402
from impls.python.solver import PythonSolver  # noqa: E402


@pytest.fixture(scope="module")
def case2d():
    c = load_case("dam_break_2d")
    sc = build_scene(c)
    p = derive_params(c)
    return p, State(sc.pos.copy(), sc.vel.copy(), np.zeros(sc.n), sc.types.copy())


@pytest.fixture(scope="module")
def ref2d(case2d):
    p, s = case2d
    r = PythonSolver(p, Options())
    r.load(s.copy())
    r.advance(1)
    one = r.state()
    r.advance(19)
    return {1: one, 20: r.state()}


@pytest.mark.parametrize("threads", [1, 2])
def test_agrees_with_python_f64(threads, case2d, ref2d):
    p, s = case2d
    sv = impls.solver_class("numba")(p, Options(threads=threads))
    sv.load(s.copy())
    sv.prepare()
    st = sv.state()
    assert np.array_equal(st.pos, s.pos) and np.array_equal(st.vel, s.vel)
    sv.advance(1)
    assert np.abs(sv.state().pos - ref2d[1].pos).max() < 1e-12
    sv.advance(19)
    o = sv.state()
    assert np.abs(o.pos - ref2d[20].pos).max() < 1e-10
    assert np.array_equal(o.types, ref2d[20].types)
    info = sv.info()
    assert info["cache_warm"] in (True, False) and info["prepare_s"] > 0


def test_f32_and_phase_timing(case2d, ref2d):
    p, s = case2d
    sv = impls.solver_class("numba")(p, Options(precision="f32", extra={"phase_timing": True}))
    sv.load(s.copy())
    sv.prepare()
    sv.advance(20)
    o = sv.state()
    assert o.pos.dtype == np.float64 and np.isfinite(o.pos).all()
    assert np.abs(o.pos - ref2d[20].pos).max() < 1e-4
    pt = sv.phase_times()
    assert pt["neighbour_build"] > 0 and pt["pressure"] > 0


def test_cuda_unavailable_without_gpu():
    ok, reason, _ = impls.availability("numba-cuda")
    if ok:
        pytest.skip("a CUDA GPU is present")
    assert reason
    with pytest.raises(Unavailable):
        impls.solver_class("numba-cuda")


def _numba_run(p, s, steps, **extra):
    sv = impls.solver_class("numba")(p, Options(threads=2, extra=extra))
    sv.load(s.copy())
    sv.prepare()
    sv.advance(steps)
    return sv, sv.state()


@pytest.mark.parametrize("m", [1, 3])
def test_cells_per_re_same_flow(m, case2d, ref2d):
    """The cell width is a speed knob only: re / M for M = 1 (the reference's grid)
    and 3 give the python reference's state to rounding, like the default M = 2."""
    p, s = case2d
    sv, st = _numba_run(p, s, 20, cells_per_re=m)
    assert sv.info()["cells_per_re"] == m
    assert np.abs(st.pos - ref2d[20].pos).max() < 1e-10
    assert np.array_equal(st.types, ref2d[20].types)


def test_neighbour_list_grows(case2d, ref2d, monkeypatch):
    """A list stride too small for the neighbourhood (2 slots) is grown, the step redone,
    and the result is unchanged."""
    import impls.numba.solver as ns
    monkeypatch.setitem(ns.CAP0, 2, 2)
    p, s = case2d
    sv, st = _numba_run(p, s, 20)
    info = sv.info()
    assert info["neighbour_list_grown"] >= 1 and info["neighbour_list_stride"] > 2
    assert np.abs(st.pos - ref2d[20].pos).max() < 1e-10


@pytest.mark.parametrize("bad", [0, 5, 1.5, "2", True])
def test_cells_per_re_rejected(bad, case2d):
    p, _ = case2d
    with pytest.raises(ValueError, match=r"cells_per_re.*allowed integers 1 to 4"):
        impls.solver_class("numba")(p, Options(extra={"cells_per_re": bad}))
