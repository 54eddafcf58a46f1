"""Numba-specific tests: agreement with the python reference, state
untouched by prepare(), float32, phase timing, cache reporting, and numba-cuda
unavailable (with the reason) on a machine without a GPU; the neighbour lists' skin
(same flow as rebuilding after every update, a fast particle forces rebuilds, bad
values refused)."""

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
    assert pt["neighbour_build"] > 0 and pt["collision_pressure"] > 0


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


# --- neighbour lists with a skin ---------------------------------------------------------

@pytest.fixture(scope="module")
def jittered2d():
    """dam_break_2d jittered, random velocities, a few ghosts: every particle moves."""
    from oracle import jittered_state
    c = load_case("dam_break_2d")
    return derive_params(c), jittered_state(build_scene(c), 3)


def _skin_run(p, s, steps, threads=2, **extra):
    sv = impls.solver_class("numba")(p, Options(threads=threads, extra=extra))
    sv.load(s.copy())
    sv.prepare()
    sv.advance(steps)
    return sv, sv.state()


@pytest.mark.parametrize("skin", [0.05, 0.1, 0.5, 2.0])
def test_skin_same_flow_as_rebuild_every_update(skin, jittered2d):
    """The skin only decides when the lists are rebuilt: any skin gives the state of
    skin = 0 (rebuild after every position update) to rounding, the same types, and
    the python reference's after 1 step."""
    p, s = jittered2d
    a, sa = _skin_run(p, s, 30, skin=0)
    b, sb = _skin_run(p, s, 30, skin=skin)
    assert a.info()["rebuilds"] >= 2 * 30      # after every position update
    assert b.info()["rebuilds"] < a.info()["rebuilds"]
    assert np.array_equal(sa.types, sb.types)
    assert np.abs(sa.pos - sb.pos).max() < 1e-10
    assert np.abs(sa.vel - sb.vel).max() < 1e-7
    r = PythonSolver(p, Options())
    r.load(s.copy())
    r.advance(1)
    _, s1 = _skin_run(p, s, 1, skin=skin)
    assert np.abs(s1.pos - r.state().pos).max() < 1e-12


def test_skin_bit_for_bit_between_thread_counts(jittered2d):
    p, s = jittered2d
    _, a = _skin_run(p, s, 20, threads=1)
    _, b = _skin_run(p, s, 20, threads=2)
    assert np.array_equal(a.pos, b.pos) and np.array_equal(a.vel, b.vel)
    assert np.array_equal(a.prs, b.prs) and np.array_equal(a.types, b.types)


def test_fast_particle_triggers_rebuild(case2d):
    """Water at rest moves far less than half the skin per step: one build serves many
    steps. One fast particle (20 m/s: 2 mm per predictor, more than half the skin
    0.1 l0 = 2 mm) forces a rebuild at every step, and the flow stays the reference's."""
    p, s = case2d
    slow, _ = _skin_run(p, s, 5)
    assert slow.info()["rebuilds"] == 1            # the build at load only
    f = s.copy()
    fluid = np.nonzero(f.types == 0)[0]
    top = fluid[np.argmax(f.pos[fluid, 1])]
    f.vel[top] = (20.0, 0.0)
    fast, sf = _skin_run(p, f, 5)
    assert fast.info()["rebuilds"] >= 5
    r = PythonSolver(p, Options())
    r.load(f.copy())
    r.advance(5)
    ref = r.state()
    assert np.array_equal(sf.types, ref.types)
    assert np.abs(sf.pos - ref.pos).max() < 1e-11


@pytest.mark.parametrize("bad", [-0.1, 2.5, float("nan"), float("inf"), "0.1", True, None])
def test_skin_rejected(bad, case2d):
    p, _ = case2d
    with pytest.raises(ValueError, match=r"options\.extra\.skin = .*allowed numbers 0 to 2"):
        impls.solver_class("numba")(p, Options(extra={"skin": bad}))
