"""The implementation contract (impls/CONTRACT.md), written once in harness/run/contract.py
(what `emps check --contract NAME` runs) and run here for every registered implementation,
one test per check: the declared precisions run and agree by observables, prepare() leaves
the state alone, threaded implementations give the same flow at every thread count, phase
times have the declared shape, options outside the schema are refused, and an
implementation that cannot run here says why. Backend files keep only what is specific."""

from __future__ import annotations

import re

import numpy as np
import pytest
from conftest import ALL_IMPLS, require

from emps_bench import impls
from emps_bench.harness.case.case import load_case
from emps_bench.harness.case.params import derive_params
from emps_bench.harness.case.scene import build_scene
from emps_bench.harness.run import contract
from emps_bench.harness.run.drive import Driver, states_at
from emps_bench.impls.base import GHOST


@pytest.fixture(scope="module")
def ctx():
    return contract.Context()


def _check(key: str, name: str, ctx) -> None:
    try:
        contract.CHECKS[key](name, ctx)
    except contract.Skip as exc:
        pytest.skip(str(exc))
    except contract.Failure as exc:
        pytest.fail(f"{name}: {key}: {exc}", pytrace=False)


@pytest.mark.parametrize("name", ALL_IMPLS)
def test_declared_precisions_run_and_agree(name, ctx):
    _check("precisions", name, ctx)


@pytest.mark.parametrize("name", ALL_IMPLS)
def test_prepare_leaves_the_state_alone(name, ctx):
    _check("prepare", name, ctx)


@pytest.mark.parametrize("name", [n for n in ALL_IMPLS if impls.get(n).threads])
def test_thread_count_gives_the_same_flow(name, ctx):
    _check("threads", name, ctx)


@pytest.mark.parametrize("name", ALL_IMPLS)
def test_phase_times_have_the_declared_shape(name, ctx):
    _check("phase-times", name, ctx)


@pytest.mark.parametrize("name", [n for n in ALL_IMPLS if impls.get(n).phases])
def test_phase_timing_changes_nothing(name, ctx):
    _check("phase-timing", name, ctx)


@pytest.mark.parametrize("name", ALL_IMPLS)
def test_out_of_range_option_refused_with_a_clear_error(name, ctx):
    _check("option-range", name, ctx)


@pytest.mark.parametrize("name", ALL_IMPLS)
def test_unknown_option_refused_with_a_clear_error(name, ctx):
    _check("unknown-option", name, ctx)


@pytest.mark.parametrize("name", ALL_IMPLS)
def test_available_or_says_why(name, ctx):
    _check("availability", name, ctx)


def test_every_contract_check_has_a_test():
    """The command and this file run one contract: no check of harness/run/contract.py
    without its test here."""
    src = open(__file__).read()
    assert all(f'_check("{k}"' in src for k in contract.CHECKS), sorted(contract.CHECKS)


# --- generic tests of what several implementations declare, parametrised over the registry.
# They are not contract checks (an implementation need not have a skin, phases of these
# names or options at all); each runs on every implementation that declares the feature.

def _declaring(option: str) -> list[str]:
    return [n for n in ALL_IMPLS if option in impls.get(n).options]


def _threads(name: str) -> int:
    return 2 if impls.get(name).threads else 1


def _bad_values(opt) -> list:
    """Values each option kind must refuse (the registry's schema, harness/impls/options.py)."""
    if opt.kind in ("int", "float"):
        bad = [opt.min - (1 if opt.kind == "int" else 0.1), opt.max + 1, "wide", True]
        return bad + ([1.5] if opt.kind == "int" else [float("nan"), float("inf")])
    if opt.kind == "bool":
        return [2, "maybe"]
    if opt.kind == "choice":
        return ["no-such-choice"] + ([max(opt.choices) + 1] if all(
            isinstance(c, int) for c in opt.choices) else [1])
    return ["\n" * 100, 5]


_OPTION_CASES = [(n, k, v) for n in ALL_IMPLS for k, o in impls.get(n).options.items()
                 for v in _bad_values(o)]


@pytest.mark.parametrize("name,key,bad", _OPTION_CASES,
                         ids=[f"{n}-{k}-{v!r}" for n, k, v in _OPTION_CASES])
def test_option_value_refused_naming_what_is_allowed(name, key, bad, case2d):
    """Every declared option refuses values outside its kind and range through the Driver
    (before the solver is built, so on every machine), with the registry's message: the
    option, the implementation, the value and what is allowed."""
    p, _ = case2d
    opt = impls.get(name).options[key]
    msg = rf"option '{key}' of {re.escape(name)}: got {re.escape(repr(bad))}; allowed: {re.escape(opt.allowed())}"
    with pytest.raises(ValueError, match=msg):
        Driver(name, p, extra={key: bad})


# phase names each implementation reports (its phase_times() after a few steps): the names
# that must be there, and those that must be > 0 (every implementation with phases reports
# neighbour_build, the serial part the report's rows read)
_CPP_PHASES = {"neighbour_build", "viscosity", "collision", "pressure", "gradient", "move", "total"}
PHASE_NAMES = {
    "cpp-classic": (_CPP_PHASES, {"neighbour_build", "total"}),
    "openmp-classic": (_CPP_PHASES, {"neighbour_build", "total"}),
    # the Verlet rebuild and the exact-list passes
    "cpp": (_CPP_PHASES | {"verlet_build", "neighbour_list"},
            {"neighbour_build", "total", "verlet_build", "neighbour_list"}),
    "openmp": (_CPP_PHASES | {"verlet_build", "neighbour_list"},
               {"neighbour_build", "total", "verlet_build", "neighbour_list"}),
    "numba": ({"neighbour_build", "collision_pressure"}, {"neighbour_build", "collision_pressure"}),
    "taichi-cpu": ({"neighbour_build", "pressure"}, "all"),
    "taichi-cpu-tuned": ({"neighbour_build", "pressure"}, "all"),
}


def test_phase_names_cover_every_implementation_with_phases():
    built_in = [n for n in ALL_IMPLS if impls.get(n).phases and not impls.get(n).origin
                and impls.get(n).device == "cpu"]
    assert sorted(built_in) == sorted(PHASE_NAMES)


@pytest.mark.parametrize("name", sorted(PHASE_NAMES))
def test_phase_names(name, case2d):
    """The phases an implementation reports by name, each >= 0, those doing work > 0; a
    reported total is at least the sum of its parts (the report never counts it twice)."""
    require(name)
    p, s = case2d
    with Driver(name, p, threads=_threads(name), extra={"phase_timing": True}) as d:
        d.load(s)
        d.prepare()
        d.advance(5)
        pt = d.phase_times()
    names, positive = PHASE_NAMES[name]
    assert set(pt) >= names, sorted(pt)
    assert all(v >= 0 for v in pt.values()), pt
    for k in (pt if positive == "all" else positive):
        assert pt[k] > 0, (k, pt)
    if "total" in pt:
        assert sum(v for k, v in pt.items() if k != "total") <= pt["total"] * 1.01 + 1e-4


# --- neighbour lists kept across steps with a skin (the `skin` option: 0 rebuilds them after
# every position update) -------------------------------------------------------------------

SKINS = (None, 0.05, 0.5, 1.0, 2.0)     # None: the default (0.1 l0 in numba and taichi)


_SKIN_RUNS: dict = {}


def _fixed(name: str) -> dict:
    """The options that keep an implementation's skin fixed (no adaptive skin_steps)."""
    return {"skin_steps": 0} if "skin_steps" in impls.get(name).options else {}


def _skin_run(name, p, s, steps, skin, threads, skin_steps=0):
    """(info, {1: state, steps: state}); one run per process for each scene (the session's
    fixtures), implementation, step count, skin, thread count and skin_steps (0: the fixed
    skin, None: the implementation's default; ignored where not declared): the skin tests share them (a Taichi solver costs
    seconds to build)."""
    key = (id(s), name, steps, skin, threads, skin_steps)
    if key not in _SKIN_RUNS:
        extra = {} if skin is None else {"skin": skin}
        if skin_steps is not None and "skin_steps" in impls.get(name).options:
            extra["skin_steps"] = skin_steps
        st, _, info = states_at(name, p, s, sorted({1, steps}), "f64", threads, extra)
        _SKIN_RUNS[key] = (info, st, s)      # s kept alive: its id is never reused
    return _SKIN_RUNS[key][:2]


@pytest.mark.parametrize("name", _declaring("skin"))
def test_skin_same_flow_as_rebuild_every_update(name, jittered2d):
    """The skin only decides when the lists are rebuilt: on a scene where every particle
    moves, every skin (the default, narrow and wide ones) gives the state of skin = 0
    (rebuilt after every position update) to rounding with the same types, the reference's
    after 1 step, and fewer rebuilds; a wide skin fewer than the default."""
    require(name)
    p, s = jittered2d
    t = _threads(name)
    ref1 = states_at(impls.role_of("reference"), p, s, [1])[0][1]
    z, sz = _skin_run(name, p, s, 30, 0, t)
    assert z["rebuilds"] >= 2 * 30                    # after every position update
    rebuilds = {}
    for skin in SKINS:
        info, st = _skin_run(name, p, s, 30, skin, t)
        rebuilds[skin] = info["rebuilds"]
        assert info["rebuilds"] < z["rebuilds"], skin
        assert np.array_equal(sz[30].types, st[30].types), skin
        assert np.abs(sz[30].pos - st[30].pos).max() < 1e-10, skin
        assert np.abs(sz[30].vel - st[30].vel).max() < 1e-7, skin
        assert np.abs(st[1].pos - ref1.pos).max() < 1e-12, skin
    assert rebuilds[1.0] < rebuilds[None], rebuilds


@pytest.mark.parametrize("name", _declaring("skin"))
@pytest.mark.parametrize("dim", [2, 3])
def test_skin_equals_skin0_on_the_dam_break(name, dim):
    """On the dam break (3D at 0.04 m) the lists are kept across many steps: the default
    and a wide skin give the state of skin = 0 within the spec's tolerances (1e-12 m
    after 1 step, 1e-9 m after 100, live particles): the neighbour sets are the same,
    only the summation order differs."""
    require(name)
    case = load_case(f"dam_break_{dim}d", ["geometry.spacing=0.04"] if dim == 3 else [])
    p, s = derive_params(case), build_scene(case).initial_state()
    t = _threads(name)
    z, sz = _skin_run(name, p, s, 100, 0, t)
    runs = [_skin_run(name, p, s, 100, skin, t) for skin in (None, 1.0)]
    for n, tol in ((1, 1e-12), (100, 1e-9)):
        for _, st in runs:
            assert np.array_equal(sz[n].types, st[n].types)
            live = sz[n].types != GHOST
            assert np.abs(sz[n].pos[live] - st[n].pos[live]).max() < tol
    assert z["rebuilds"] >= 2 * 100                   # skin 0: every position update
    assert runs[0][0]["rebuilds"] < 100 // 4          # kept across steps
    assert runs[1][0]["rebuilds"] < 100 // 4


@pytest.mark.parametrize("name", _declaring("skin_steps"))
def test_adaptive_skin_keeps_the_neighbour_sets_of_skin0(name):
    """The skin re-chosen at each rebuild (skin_steps, the default and a short target) only
    decides when the lists are rebuilt: on the dam break at dt 5e-4, where a fixed small
    skin is outgrown within a step or two, 400 steps give the state of skin 0 (lists rebuilt
    after every position update) with the same types, positions to 1e-9 m and the same
    neighbour pairs where reported, with far fewer rebuilds; the chosen skin lies within
    [0.05, 1] l0 and is reported; at 1 and 2 threads the state is the same bit for bit."""
    require(name)
    case = load_case("dam_break_2d", ["run.dt=5e-4"])
    p, s = derive_params(case), build_scene(case).initial_state()
    t, steps = _threads(name), 400
    z, sz = _skin_run(name, p, s, steps, 0, t)
    assert z["rebuilds"] >= 2 * steps
    for n in (None, 4):
        info, st = _skin_run(name, p, s, steps, None, t, skin_steps=n)
        if n is not None:
            assert int(info["skin_steps"]) == n
        assert 0.05 - 1e-12 <= float(info["skin_l0"]) <= 1.0 + 1e-12, info["skin_l0"]
        assert info["rebuilds"] < steps // 2, (n, info["rebuilds"])
        assert np.array_equal(sz[steps].types, st[steps].types), n
        live = sz[steps].types != GHOST
        assert np.abs(sz[steps].pos[live] - st[steps].pos[live]).max() < 1e-9, n
        if "neighbour_pairs" in info:
            assert info["neighbour_pairs"] == z["neighbour_pairs"], n
        if impls.get(name).threads:
            _, one = _skin_run(name, p, s, steps, None, 1, skin_steps=n)
            a, b = one[steps], st[steps]
            assert np.array_equal(a.pos, b.pos) and np.array_equal(a.vel, b.vel), n
            assert np.array_equal(a.prs, b.prs) and np.array_equal(a.types, b.types), n


@pytest.mark.parametrize("name", [n for n in _declaring("skin") if impls.get(n).threads])
def test_skin_bit_for_bit_between_thread_counts(name, jittered2d):
    """The lists' rebuild decision does not depend on the thread count: 1 and 2 threads give
    the same state bit for bit (the default and a wide skin)."""
    require(name)
    p, s = jittered2d
    for skin in (None, 1.0):
        _, a = _skin_run(name, p, s, 30, skin, 1)
        _, b = _skin_run(name, p, s, 30, skin, 2)
        a, b = a[30], b[30]
        assert np.array_equal(a.pos, b.pos) and np.array_equal(a.vel, b.vel), skin
        assert np.array_equal(a.prs, b.prs) and np.array_equal(a.types, b.types), skin


@pytest.mark.parametrize("name", _declaring("skin"))
def test_fast_particle_triggers_rebuild(name, case2d):
    """With a skin of 0.1 l0 (numba's and taichi's default; cpp's is 0.15): water at rest
    moves far less than half the skin per step, so the first build (at load, prepare or the
    first step; at most 2) serves many steps. One fast particle (40 m/s: 4 mm = 0.2 l0 per
    predictor, more than the whole skin, so whether the rule adds the two largest
    displacements or doubles the largest) forces a rebuild at every step, and the flow
    stays the reference's."""
    require(name)
    p, s = case2d
    t, skin = _threads(name), {"skin": 0.1, **_fixed(name)}
    with Driver(name, p, threads=t, extra=skin) as d:
        d.load(s)
        d.prepare()
        d.advance(5)
        first = d.info()["rebuilds"]
        d.advance(5)
        assert 1 <= first <= 2 and d.info()["rebuilds"] == first
    f = s.copy()
    fluid = np.nonzero(f.types == 0)[0]
    f.vel[fluid[np.argmax(f.pos[fluid, 1])]] = (40.0, 0.0)
    sf, _, info = states_at(name, p, f, [5], threads=t, extra=skin)
    assert info["rebuilds"] >= 5
    ref = states_at(impls.role_of("reference"), p, f, [5])[0][5]
    assert np.array_equal(sf[5].types, ref.types)
    assert np.abs(sf[5].pos - ref.pos).max() < 1e-11


@pytest.mark.parametrize("name", _declaring("cells_per_re"))
@pytest.mark.parametrize("m", [1, 2, 3])
def test_cells_per_re_same_flow(name, m, case2d, ref2d):
    """The cell width is a speed knob only: re / M for M = 1 (the reference's grid), 2 and
    3 give the reference's state to rounding."""
    require(name)
    p, s = case2d
    st, _, info = states_at(name, p, s, [20], threads=_threads(name), extra={"cells_per_re": m})
    if "cells_per_re" in info:
        assert int(info["cells_per_re"]) == m
    assert np.array_equal(st[20].types, ref2d[20].types)
    assert np.abs(st[20].pos - ref2d[20].pos).max() < 1e-10
