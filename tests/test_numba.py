"""Numba-specific tests (the generic contract is tests/test_contract.py): the JIT cache
and phase names in info() / phase_times(), the cell width knob, list-stride growth, and
the neighbour lists' skin (same flow as rebuilding after every update, a fast particle
forces rebuilds, bit for bit between thread counts, bad values refused by the solver
itself)."""

import numpy as np
import pytest

pytest.importorskip("numba")

from emps_bench import impls  # noqa: E402
from emps_bench.harness.case.case import load_case  # noqa: E402
from emps_bench.harness.case.params import derive_params  # noqa: E402
from emps_bench.harness.case.scene import build_scene  # noqa: E402
from emps_bench.harness.run.drive import Driver, states_at  # noqa: E402
from emps_bench.impls.base import Options  # noqa: E402

REF = impls.role_of("reference")


@pytest.fixture(scope="module")
def case2d():
    c = load_case("dam_break_2d")
    return derive_params(c), build_scene(c).initial_state()


@pytest.fixture(scope="module")
def ref2d(case2d):
    p, s = case2d
    return states_at(REF, p, s, [1, 20])[0]


def test_info_reports_the_jit_cache(case2d):
    p, s = case2d
    _, _, info = states_at("numba", p, s, [1])
    assert info["cache_warm"] in (True, False) and info["prepare_s"] > 0


def test_phase_names(case2d):
    p, s = case2d
    with Driver("numba", p, extra={"phase_timing": True}) as d:
        d.load(s)
        d.prepare()
        d.advance(5)
        pt = d.phase_times()
    assert pt["neighbour_build"] > 0 and pt["collision_pressure"] > 0


def _run(p, s, steps, threads=2, **extra):
    """(info, state) after `steps` steps through the one run loop."""
    st, _, info = states_at("numba", p, s, [steps], "f64", threads, extra)
    return info, st[steps]


@pytest.mark.parametrize("m", [1, 3])
def test_cells_per_re_same_flow(m, case2d, ref2d):
    """The cell width is a speed knob only: re / M for M = 1 (the reference's grid)
    and 3 give the python reference's state to rounding, like the default M = 2."""
    p, s = case2d
    info, st = _run(p, s, 20, cells_per_re=m)
    assert info["cells_per_re"] == m
    assert np.abs(st.pos - ref2d[20].pos).max() < 1e-10
    assert np.array_equal(st.types, ref2d[20].types)


def test_neighbour_list_grows(case2d, ref2d, monkeypatch):
    """A list stride too small for the neighbourhood (2 slots) is grown, the step redone,
    and the result is unchanged."""
    import emps_bench.impls.numba.solver as ns
    monkeypatch.setitem(ns.CAP0, 2, 2)
    p, s = case2d
    info, st = _run(p, s, 20)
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


@pytest.mark.parametrize("skin", [0.05, 0.1, 0.5, 2.0])
def test_skin_same_flow_as_rebuild_every_update(skin, jittered2d):
    """The skin only decides when the lists are rebuilt: any skin gives the state of
    skin = 0 (rebuild after every position update) to rounding, the same types, and
    the python reference's after 1 step."""
    p, s = jittered2d
    a, sa = _run(p, s, 30, skin=0)
    b, sb = _run(p, s, 30, skin=skin)
    assert a["rebuilds"] >= 2 * 30      # after every position update
    assert b["rebuilds"] < a["rebuilds"]
    assert np.array_equal(sa.types, sb.types)
    assert np.abs(sa.pos - sb.pos).max() < 1e-10
    assert np.abs(sa.vel - sb.vel).max() < 1e-7
    _, s1 = _run(p, s, 1, skin=skin)
    assert np.abs(s1.pos - states_at(REF, p, s, [1])[0][1].pos).max() < 1e-12


def test_skin_bit_for_bit_between_thread_counts(jittered2d):
    p, s = jittered2d
    _, a = _run(p, s, 20, threads=1)
    _, b = _run(p, s, 20, threads=2)
    assert np.array_equal(a.pos, b.pos) and np.array_equal(a.vel, b.vel)
    assert np.array_equal(a.prs, b.prs) and np.array_equal(a.types, b.types)


def test_fast_particle_triggers_rebuild(case2d):
    """Water at rest moves far less than half the skin per step: one build serves many
    steps. One fast particle (20 m/s: 2 mm per predictor, more than half the skin
    0.1 l0 = 2 mm) forces a rebuild at every step, and the flow stays the reference's."""
    p, s = case2d
    slow, _ = _run(p, s, 5)
    assert slow["rebuilds"] == 1            # the build at load only
    f = s.copy()
    fluid = np.nonzero(f.types == 0)[0]
    top = fluid[np.argmax(f.pos[fluid, 1])]
    f.vel[top] = (20.0, 0.0)
    fast, sf = _run(p, f, 5)
    assert fast["rebuilds"] >= 5
    ref = states_at(REF, p, f, [5])[0][5]
    assert np.array_equal(sf.types, ref.types)
    assert np.abs(sf.pos - ref.pos).max() < 1e-11


@pytest.mark.parametrize("bad", [-0.1, 2.5, float("nan"), float("inf"), "0.1", True, None])
def test_skin_rejected(bad, case2d):
    p, _ = case2d
    with pytest.raises(ValueError, match=r"options\.extra\.skin = .*allowed numbers 0 to 2"):
        impls.solver_class("numba")(p, Options(extra={"skin": bad}))
