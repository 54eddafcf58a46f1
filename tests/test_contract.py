"""The implementation contract (impls/CONTRACT.md), written once and run for every
registered implementation: the declared precisions run and agree by observables, prepare()
leaves the state alone, threaded implementations give the same flow at every thread count,
phase times have the declared shape, options outside the schema are refused, and an
implementation that cannot run here says why. Backend files keep only what is specific."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ALL_IMPLS, require

import impls
from harness.case.case import load_case
from harness.case.params import derive_params
from harness.case.scene import build_scene
from harness.run.drive import Driver, states_at
from harness.run.runner import RunConfig, RunError, run_case
from impls.base import Unavailable

STEPS = 20          # short enough for python, long enough for the front to move


@pytest.fixture(scope="module")
def scene2d():
    case = load_case("dam_break_2d")
    scene = build_scene(case)
    return case, scene, derive_params(case)


@pytest.fixture(scope="module")
def ref_f64(scene2d):
    case, scene, params = scene2d
    states, _, _ = states_at(impls.role_of("reference"), params, scene.initial_state(), [1, STEPS])
    return states


def _fluid_front(st, l0):
    fl = st.types == 0
    return float(st.pos[fl, 0].max() + 0.5 * l0) if fl.any() else float("nan")


@pytest.mark.parametrize("name", ALL_IMPLS)
def test_declared_precisions_run_and_agree(name, scene2d, ref_f64):
    """f64: the spec's agreement with the reference (1e-12 m after 1 step, 1e-9 m after
    20); every other declared precision by observables."""
    require(name)
    case, scene, params = scene2d
    spec = impls.get(name)
    ref1, ref_f64 = ref_f64[1], ref_f64[STEPS]
    for prec in spec.precisions:
        states, _, info = states_at(name, params, scene.initial_state(), [1, STEPS], prec,
                                    2 if spec.threads else 1)
        st = states[STEPS]
        if prec == "f64":
            d1 = float(np.abs(states[1].pos - ref1.pos).max())
            assert d1 < 1e-12, (name, d1)
        assert st.pos.dtype == np.float64 and st.pos.shape == ref_f64.pos.shape
        assert np.array_equal(st.types, ref_f64.types), prec
        assert np.isfinite(st.pos).all() and np.isfinite(st.prs).all()
        dx = float(np.abs(st.pos - ref_f64.pos).max())
        if prec == "f64":
            assert dx < 1e-9, (name, dx)
        else:   # a separate configuration, compared by observables (spec section 5)
            assert dx < 1e-4, (name, prec, dx)
            assert abs(_fluid_front(st, params.l0) - _fluid_front(ref_f64, params.l0)) < params.l0
            p_ref, p = ref_f64.prs.max(), st.prs.max()
            assert abs(p - p_ref) <= 0.05 * p_ref + 1.0, (name, p, p_ref)


@pytest.mark.parametrize("name", ALL_IMPLS)
def test_prepare_leaves_the_state_alone(name, scene2d):
    require(name)
    case, scene, params = scene2d
    st0 = scene.initial_state()
    with Driver(name, params) as d:
        d.load(st0)
        before = d.state()
        d.prepare()
        d.prepare()                      # twice: idempotent
        after = d.state()
        for a, b in ((before.pos, st0.pos), (after.pos, st0.pos), (before.vel, st0.vel),
                     (after.vel, st0.vel), (after.types, st0.types)):
            assert np.array_equal(a, b)
        d.advance(1)
        assert d.step == 1 and not np.array_equal(d.state().pos, st0.pos)


@pytest.mark.parametrize("name", [n for n in ALL_IMPLS if impls.get(n).threads])
def test_thread_count_gives_the_same_flow(name, scene2d):
    require(name)
    case, scene, params = scene2d
    st1, _, _ = states_at(name, params, scene.initial_state(), [STEPS], "f64", 1)
    st2, _, _ = states_at(name, params, scene.initial_state(), [STEPS], "f64", 2)
    a, b = st1[STEPS], st2[STEPS]
    assert np.array_equal(a.types, b.types)
    assert float(np.abs(a.pos - b.pos).max()) < 1e-12


@pytest.mark.parametrize("name", ALL_IMPLS)
def test_phase_times_have_the_declared_shape(name, scene2d):
    require(name)
    case, scene, params = scene2d
    spec = impls.get(name)
    extra = {"phase_timing": True} if spec.phases else {}
    with Driver(name, params, extra=extra) as d:
        d.load(scene.initial_state())
        d.prepare()
        d.advance(3)
        pt = d.phase_times()
    assert isinstance(pt, dict)
    if spec.phases:
        assert pt, f"{name} declares phases but reports none"
        assert all(isinstance(v, float) and v >= 0.0 for v in pt.values()), pt
    else:
        assert pt == {}


@pytest.mark.parametrize("name", [n for n in ALL_IMPLS if impls.get(n).phases])
def test_phase_timing_changes_nothing(name, scene2d):
    """Timing each phase separately computes the same flow (to rounding)."""
    require(name)
    case, scene, params = scene2d
    plain, _, _ = states_at(name, params, scene.initial_state(), [STEPS])
    timed, _, _ = states_at(name, params, scene.initial_state(), [STEPS],
                            extra={"phase_timing": True})
    assert np.array_equal(plain[STEPS].types, timed[STEPS].types)
    assert float(np.abs(plain[STEPS].pos - timed[STEPS].pos).max()) < 1e-12


def _out_of_range(opt):
    """A value each option kind must refuse."""
    if opt.kind in ("int", "float"):
        return opt.max + 1
    if opt.kind == "choice":
        return "no-such-choice"
    if opt.kind == "bool":
        return "maybe"
    return "\n" * 100


@pytest.mark.parametrize("name", ALL_IMPLS)
def test_out_of_range_option_refused_with_a_clear_error(name, scene2d):
    """Every declared option, given a value outside its range, is refused before
    anything is built, naming the implementation, the option and what is allowed."""
    case, _, _ = scene2d
    schema = impls.get(name).options
    if not schema:
        pytest.skip(f"{name} declares no options")
    for key, opt in schema.items():
        with pytest.raises(RunError) as ei:
            run_case(case, RunConfig(impl=name, steps=1, record=False,
                                     extra={key: _out_of_range(opt)}))
        msg = str(ei.value)
        assert key in msg and name in msg and "allowed" in msg, msg


@pytest.mark.parametrize("name", ALL_IMPLS)
def test_unknown_option_refused_with_a_clear_error(name, scene2d):
    """Checked before availability: the same message on every machine."""
    case, _, _ = scene2d
    with pytest.raises(RunError) as ei:
        run_case(case, RunConfig(impl=name, steps=1, record=False, extra={"no_such_option": 1}))
    msg = str(ei.value)
    assert "no_such_option" in msg and name in msg and "allowed options" in msg


@pytest.mark.parametrize("name", ALL_IMPLS)
def test_available_or_says_why(name):
    ok, reason, cls = impls.availability(name)
    if ok:
        assert reason is None and cls is not None
    else:
        assert isinstance(reason, str) and reason.strip() and "\n" not in reason
        assert cls is None
        with pytest.raises(Unavailable, match="."):
            impls.solver_class(name)
